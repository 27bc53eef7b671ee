"""The ``omotion`` command group. Commands are loaded lazily from ``omotion.cli.<module>``."""

from __future__ import annotations

import importlib
import logging

import click

from .. import __version__

# command name -> (module, attribute). Each module owns its command.
COMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("omotion.cli.simulate", "simulate"),
    "ingest": ("omotion.cli.ingest", "ingest"),
    "info": ("omotion.cli.mcaptools", "info"),
    "doctor": ("omotion.cli.mcaptools", "doctor"),
    "recover": ("omotion.cli.mcaptools", "recover"),
    "calibrate": ("omotion.cli.calibrate", "calibrate"),
    "fuse": ("omotion.cli.fuse", "fuse"),
    "bench": ("omotion.cli.bench", "bench"),
    "report": ("omotion.cli.report", "report"),
    "run": ("omotion.cli.run", "run"),
    "batch": ("omotion.cli.batch", "batch"),
    "record": ("omotion.cli.record", "record"),
}


class LazyGroup(click.Group):
    def list_commands(self, ctx: click.Context) -> list[str]:
        names = []
        for name, (mod, _) in COMMANDS.items():
            if importlib.util.find_spec(mod) is not None:
                names.append(name)
        return sorted(names)

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name not in COMMANDS:
            return None
        mod, attr = COMMANDS[name]
        if importlib.util.find_spec(mod) is None:
            return None
        return getattr(importlib.import_module(mod), attr)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="omotion")
@click.option("-v", "--verbose", count=True, help="More log output on stderr (-vv for debug).")
@click.option("-q", "--quiet", is_flag=True, help="Only errors on stderr.")
@click.pass_context
def cli(ctx: click.Context, verbose: int, quiet: bool) -> None:
    """omotion: O-Motion AHRS recordings to calibrated orientation and clinician-ready reports.

    Pipeline: simulate | ingest → calibrate → fuse → report (or `run` for all, `batch` for a study).
    """
    level = logging.ERROR if quiet else (logging.WARNING, logging.INFO, logging.DEBUG)[min(verbose, 2)]
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    ctx.ensure_object(dict)
    ctx.obj["quiet"] = quiet
