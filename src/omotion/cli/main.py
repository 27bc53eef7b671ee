"""The ``omotion`` command group. Commands are loaded lazily from ``omotion.cli.<module>``."""

from __future__ import annotations

import importlib
import importlib.util
import logging
import os
import sys
import warnings
from typing import Any

import click

from ..errors import OmotionError
from .common import InterruptedClickError, OmotionClickError, os_error_message
from .options import quiet_option, verbose_option

#: Python warnings (from numpy, pandas, matplotlib...) go to this logger at INFO: shown with -v,
#: never on stderr otherwise (a command's findings are in its outputs, not in warnings).
warnings_log = logging.getLogger("omotion.warnings")
log = logging.getLogger("omotion.cli")


def _log_warning(message: Any, category: type[Warning], filename: str, lineno: int, file=None, line=None):
    # the category and message only: a warning's source path says nothing to a user
    warnings_log.info("%s: %s", category.__name__, message)


# command name -> (module, attribute). Each module owns its command.
COMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("omotion.cli.simulate", "simulate"),
    "ingest": ("omotion.cli.ingest", "ingest"),
    "info": ("omotion.cli.mcaptools", "info"),
    "doctor": ("omotion.cli.mcaptools", "doctor"),
    "recover": ("omotion.cli.mcaptools", "recover"),
    "calibrate": ("omotion.cli.calibrate", "calibrate"),
    "calibrations": ("omotion.cli.calibrations", "calibrations"),
    "fuse": ("omotion.cli.fuse", "fuse"),
    "bench": ("omotion.cli.bench", "bench"),
    "report": ("omotion.cli.report", "report"),
    "run": ("omotion.cli.run", "run"),
    "batch": ("omotion.cli.batch", "batch"),
    "record": ("omotion.cli.record", "record"),
}


class LazyGroup(click.Group):
    """The command group: commands imported on first use (:data:`COMMANDS`); errors become messages."""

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

    def invoke(self, ctx: click.Context) -> Any:
        """Run the command with Python warnings routed to logging, and the errors of every command
        (decorated with ``handle_errors`` or not) turned into messages: OS errors exit 1 with the path
        and what to do, Ctrl-C exits 130.
        """
        # worker processes (batch's process pool) start fresh interpreters: without -v they ignore
        # warnings from the start (the variable is restored after the command)
        env_before = os.environ.get("PYTHONWARNINGS")
        if not ctx.params.get("verbose"):
            os.environ["PYTHONWARNINGS"] = "ignore"
        try:
            with warnings.catch_warnings():  # restores the filters and showwarning on the way out
                warnings.simplefilter("default")  # each warning once per place, to the log
                warnings.showwarning = _log_warning
                return super().invoke(ctx)
        except (click.ClickException, click.exceptions.Exit, click.Abort):
            raise  # click's own: a usage error, ctx.exit(code)
        except OmotionError as exc:
            raise OmotionClickError(str(exc)) from exc
        except BrokenPipeError:
            # stdout closed by its reader (`omotion info ... | head`): no message, no flush error at exit
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            raise click.exceptions.Exit(1) from None
        except OSError as exc:
            raise OmotionClickError(os_error_message(exc)) from exc
        except KeyboardInterrupt as exc:
            raise InterruptedClickError() from exc
        except Exception as exc:  # noqa: BLE001 - a bug: a message here, the traceback with -vv
            log.debug("internal error", exc_info=True)
            from .. import __version__

            raise OmotionClickError(
                f"internal error (a bug in omotion {__version__}): {type(exc).__name__}: {exc}; "
                "please report it with the command and its input (-vv shows the traceback)"
            ) from exc
        finally:
            if env_before is None:
                os.environ.pop("PYTHONWARNINGS", None)
            else:
                os.environ["PYTHONWARNINGS"] = env_before


def _show_version(ctx: click.Context, param: click.Parameter, value: bool) -> None:
    # the version is read (importlib.metadata, ~0.1 s) only when asked for, not to print help
    if not value or ctx.resilient_parsing:
        return
    from .. import __version__

    click.echo(f"omotion, version {__version__}")
    ctx.exit(0)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.option(
    "--version",
    is_flag=True,
    is_eager=True,
    expose_value=False,
    callback=_show_version,
    help="Show the version and exit.",
)
@verbose_option
@quiet_option
@click.pass_context
def cli(ctx: click.Context, verbose: int, quiet: bool) -> None:
    """omotion: O-Motion AHRS recordings to calibrated orientation and clinician-ready reports.

    Pipeline: simulate | ingest → calibrate → fuse → report (or `run` for all, `batch` for a study).
    """
    level = logging.ERROR if quiet else (logging.WARNING, logging.INFO, logging.DEBUG)[min(verbose, 2)]
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    _log_deprecations()
    _exit_without_collections()
    ctx.ensure_object(dict)
    ctx.obj["quiet"] = quiet


_exit_registered: list[bool] = []


def _exit_without_collections() -> None:
    """Freeze this process's objects for the collector when it exits (:func:`gc.freeze` as an atexit
    handler, registered once per process): the interpreter's finalization otherwise runs full
    collections over every object of the imported pipeline while it tears the modules down, after
    the command's outputs are written and before the shell gets its prompt back (measured on
    ``omotion batch``: a process with what the batch imports, 624 modules, exits 0.21-0.26 s after its
    last statement, 0.02-0.04 s frozen). Objects are still freed as their last reference goes; only
    cycles still alive at exit are left to the OS, as they are to any process that ends. Changes
    nothing before the exit.
    """
    if not _exit_registered:
        import atexit
        import gc

        atexit.register(gc.freeze)
        _exit_registered.append(True)


def _log_deprecations() -> None:
    """Show omotion's deprecation warnings (a renamed filter, an old option spelling) as logged warnings
    on stderr; every other warning goes on to the handler in place (:func:`_log_warning`, set by
    :meth:`LazyGroup.invoke`: logged at INFO, so shown only with -v).
    """
    from ..errors import OmotionDeprecationWarning

    warnings.simplefilter("default", OmotionDeprecationWarning)  # once per place it is raised
    show = warnings.showwarning
    if getattr(show, "_omotion", False):
        return

    def showwarning(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, OmotionDeprecationWarning):
            logging.getLogger("omotion").warning("%s", message)
        else:
            show(message, category, filename, lineno, file, line)

    showwarning._omotion = True  # type: ignore[attr-defined]
    warnings.showwarning = showwarning


if __name__ == "__main__":  # python -m omotion.cli.main (as the `omotion` entry point)
    cli(prog_name="omotion")
