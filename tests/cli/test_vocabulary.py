"""One CLI vocabulary (issue 10 item 8, issue 16's CLI items): ``-o/--output`` on every command that
writes, ``--filter`` repeatable and comma separated, the old spellings working with a warning, an unknown
filter named with the known ones, ``--list-filters`` without a SESSION, ``--help`` without numpy.

Real commands on simulator files; a subprocess where stderr or the imported modules matter.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from omotion.cli.main import COMMANDS, cli
from omotion.cli.options import parse_filter_names

SRC = str(Path(__file__).resolve().parents[2] / "src")
CLI = "import sys; from omotion.cli.main import cli; cli(sys.argv[1:], prog_name='omotion')"

#: Every command of the group: what it writes through -o/--output ("file", "folder"), or None when it
#: writes nothing. A new command must be entered here (test_every_command_is_classified).
WRITES: dict[str, str | None] = {
    "simulate": "folder",
    "ingest": "folder",
    "calibrate": "file",
    "fuse": "file",
    "report": "file",
    "recover": "file",
    "run": "folder",
    "batch": "folder",
    "record": "folder",
    "info": None,
    "doctor": None,
    "calibrations": None,
    "bench": None,
}
#: the old spellings of -o/--output, kept for one release
OLD_OUTPUT = {
    "simulate": "--out",
    "ingest": "--out-dir",
    "run": "--out-dir",
    "batch": "--out-dir",
    "record": "--out",
}
#: the commands taking --filter (and --list-filters)
FILTER_COMMANDS = [["fuse"], ["run"], ["batch"], ["bench", "table1"], ["bench", "broad"], ["bench", "speed"]]
NUMERIC = ("numpy", "scipy", "pandas", "matplotlib", "h5py", "numba", "importlib.metadata")


def _omotion(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": SRC}  # MPLCONFIGDIR: conftest's throwaway home
    return subprocess.run(
        [sys.executable, "-c", CLI, *args], capture_output=True, text=True, env=env, cwd=cwd, timeout=600
    )


def _invoke(*args: str):
    return CliRunner().invoke(cli, list(args))


def _registered() -> list[str]:
    from omotion.fusion.base import registry

    return sorted(registry())


# ---------------------------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A simulated raw export, its session MCAP, a sweep's MCAP and a fused MCAP (all by the CLI)."""
    d = tmp_path_factory.mktemp("vocab")
    r = _invoke("simulate", "--motion", "static", "--duration", "20", "-o", str(d / "raw"))
    assert r.exit_code == 0, r.output
    r = _invoke("simulate", "--motion", "figure8", "--duration", "20", "-o", str(d / "sweep"))
    assert r.exit_code == 0, r.output
    raw = d / "raw" / "SIM01-static.txt"
    r = _invoke("ingest", str(raw), str(d / "sweep" / "SIM01-figure8.txt"), "-o", str(d / "sessions"))
    assert r.exit_code == 0, r.output
    session, sweep = d / "sessions" / "SIM01-static.mcap", d / "sessions" / "SIM01-figure8.mcap"
    r = _invoke("fuse", str(session), "--filter", "paper,ecompass", "-o", str(d / "fused.mcap"))
    assert r.exit_code == 0, r.output
    return {"dir": d, "raw": raw, "session": session, "sweep": sweep, "fused": d / "fused.mcap"}


# ---------------------------------------------------------------------------------------- -o / --output
def test_every_command_is_classified():
    assert set(COMMANDS) <= set(WRITES), f"enter {sorted(set(COMMANDS) - set(WRITES))} in WRITES"


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_help_shows_output_and_no_old_spelling(name):
    r = _invoke(name, "--help")
    assert r.exit_code == 0, r.output
    kind = WRITES[name]
    if kind is None:
        assert "-o, --output" not in r.output
    else:
        assert f"-o, --output {kind.upper()}" in r.output
    for old in ("--out-dir", "--out ", "--filters"):
        assert old not in r.output


def test_every_writer_writes_through_o(files, tmp_path):
    """A real run of each cheap writer with -o (simulate, ingest, fuse: by the fixture)."""
    d = files["dir"]
    assert files["raw"].is_file() and files["session"].is_file() and files["fused"].is_file()
    r = _invoke(
        "calibrate",
        str(files["session"]),
        "--sweep",
        str(files["sweep"]),
        "-o",
        str(tmp_path / "cal.json"),
        "--force",
    )
    assert r.exit_code == 0, r.output
    assert len(json.loads((tmp_path / "cal.json").read_text())["offset_ut"]) == 3
    r = _invoke("recover", str(files["fused"]), "-o", str(tmp_path / "rec.mcap"))
    assert r.exit_code == 0, r.output
    assert (tmp_path / "rec.mcap").stat().st_size > 0
    r = _invoke("report", str(files["fused"]), "--output", str(tmp_path / "r.html"))
    assert r.exit_code == 0, r.output
    assert (tmp_path / "r.html").read_text(encoding="utf-8").startswith("<!DOCTYPE html>")
    assert d.is_dir()


@pytest.mark.parametrize("name", ["calibrate", "fuse", "report", "recover", "ingest", "run", "batch"])
def test_missing_output_is_a_usage_error(files, name):
    arg = {
        "calibrate": files["session"],
        "fuse": files["session"],
        "report": files["fused"],
        "recover": files["fused"],
        "ingest": files["raw"],
        "run": files["raw"],
        "batch": files["dir"] / "raw",
    }[name]
    r = _invoke(name, str(arg))
    assert r.exit_code == 2 and "Missing option '-o' / '--output'" in r.output


# ------------------------------------------------------------------------------------------ old spellings
def test_old_output_spellings_work_and_warn(files, tmp_path):
    p = _omotion("simulate", "--motion", "static", "--duration", "20", "--out", str(tmp_path / "raw"))
    assert p.returncode == 0, p.stderr
    assert "option --out is deprecated and will be removed in the next release; use -o/--output" in p.stderr
    assert (tmp_path / "raw" / "SIM01-static.txt").is_file()
    p = _omotion("ingest", str(tmp_path / "raw" / "SIM01-static.txt"), "--out-dir", str(tmp_path / "s"))
    assert p.returncode == 0, p.stderr
    assert "option --out-dir is deprecated" in p.stderr and "use -o/--output" in p.stderr
    assert (tmp_path / "s" / "SIM01-static.mcap").is_file()
    # batch: the old spelling reaches the output (the study's own error, not a missing -o)
    (tmp_path / "empty").mkdir()
    p = _omotion("batch", str(tmp_path / "empty"), "--out-dir", str(tmp_path / "b"))
    assert p.returncode == 1 and "option --out-dir is deprecated" in p.stderr
    assert "no sessions in the study folder" in p.stderr
    p = _omotion("bench", "table1", "--filters", "ecompass", "--json")
    assert p.returncode == 0, p.stderr
    assert "option --filters is deprecated and will be removed in the next release; use --filter" in p.stderr
    assert {row["filter"] for row in json.loads(p.stdout)["rows"]} == {"ecompass"}


def test_old_and_new_spelling_disagreeing_is_refused(tmp_path):
    r = _invoke("simulate", "--motion", "static", "-o", str(tmp_path / "a"), "--out", str(tmp_path / "b"))
    assert r.exit_code == 2 and "--out and -o/--output both given with different values" in r.output
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_old_spelling_warning_hidden_with_quiet(tmp_path):
    (tmp_path / "empty").mkdir()
    p = _omotion("-q", "batch", str(tmp_path / "empty"), "--out-dir", str(tmp_path / "b"))
    assert p.returncode == 1 and "deprecated" not in p.stderr


# -------------------------------------------------------------------------------------------- --filter
def test_filter_names_parse():
    assert (
        parse_filter_names(["paper,ecompass"])
        == parse_filter_names(["paper", "ecompass"])
        == ("paper", "ecompass")
    )
    assert parse_filter_names([" paper , ecompass", "paper"]) == ("paper", "ecompass")  # order, no duplicate
    assert parse_filter_names([]) == ()


def test_fuse_filter_comma_equals_repeated(files, tmp_path):
    from omotion.mcap import read_fused

    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    r = _invoke("fuse", str(files["session"]), "--filter", "madgwick,ecompass", "-o", str(a))
    assert r.exit_code == 0, r.output
    r = _invoke("fuse", str(files["session"]), "--filter", "madgwick", "--filter", "ecompass", "-o", str(b))
    assert r.exit_code == 0, r.output
    fa, fb = read_fused(a), read_fused(b)
    assert list(fa.orientations) == list(fb.orientations) == ["madgwick", "ecompass"]
    for name in fa.orientations:
        assert (fa.orientations[name].quat == fb.orientations[name].quat).all()


def test_run_filter_comma_equals_repeated(files, tmp_path):
    """The second spelling finds the first's outputs up to date: run.json's options are the same."""
    out = tmp_path / "run"
    p = _omotion(
        "run", str(files["raw"]), "-o", str(out), "--no-pdf", "--filter", "paper,ecompass", cwd=tmp_path
    )
    assert p.returncode == 0, p.stderr
    run_json = json.loads((out / "run.json").read_text())
    assert "paper" in json.dumps(run_json) and "ecompass" in json.dumps(run_json)
    p = _omotion(
        "run",
        str(files["raw"]),
        "-o",
        str(out),
        "--no-pdf",
        "--filter",
        "paper",
        "--filter",
        "ecompass",
        cwd=tmp_path,
    )
    assert p.returncode == 0 and "up to date" in p.stderr, p.stderr
    # the old -o spelling reaches the same folder
    p = _omotion(
        "run",
        str(files["raw"]),
        "--out-dir",
        str(out),
        "--no-pdf",
        "--filter",
        "paper,ecompass",
        cwd=tmp_path,
    )
    assert p.returncode == 0 and "up to date" in p.stderr and "option --out-dir is deprecated" in p.stderr
    # the check can fail: another main filter is another run
    p = _omotion(
        "run", str(files["raw"]), "-o", str(out), "--no-pdf", "--filter", "ecompass,paper", cwd=tmp_path
    )
    assert p.returncode == 1 and "outputs exist from a different run" in p.stderr


@pytest.mark.parametrize("cmd", FILTER_COMMANDS, ids=" ".join)
@pytest.mark.parametrize("value", ["nope", "paper,nope", "paper,,ecompass"])
def test_unknown_filter_names_it_and_the_known_ones(files, tmp_path, cmd, value):
    args = {
        "fuse": [str(files["session"]), "-o", str(tmp_path / "f.mcap")],
        "run": [str(files["raw"]), "-o", str(tmp_path / "r")],
        "batch": [str(files["dir"] / "raw"), "-o", str(tmp_path / "b")],
        "broad": [str(tmp_path)],
    }.get(cmd[-1], [])
    r = _invoke(*cmd, *args, "--filter", value)
    assert r.exit_code == 2, r.output
    assert "Invalid value for '--filter'" in r.output
    assert ("unknown filter 'nope'" if "nope" in value else "an empty filter name") in r.output
    assert "known filters: " + ", ".join(_registered()) in r.output
    assert not any(tmp_path.iterdir()) or cmd[-1] == "broad"  # nothing written


def test_deprecated_filter_name_still_works(files, tmp_path):
    r = _invoke("fuse", str(files["session"]), "--filter", "omotion,ecompass", "-o", str(tmp_path / "f.mcap"))
    assert r.exit_code == 0, r.output
    assert "filters: paper, ecompass" in r.output


@pytest.mark.parametrize("cmd", FILTER_COMMANDS, ids=" ".join)
def test_list_filters_needs_no_session(cmd):
    r = _invoke(*cmd, "--list-filters")
    assert r.exit_code == 0, r.output
    listed = [line.split()[0] for line in r.output.splitlines() if line.strip()]
    assert listed == _registered()


# ---------------------------------------------------------------------------------- the shared help texts
@pytest.mark.parametrize("option", ["--overwrite", "--json", "--config"])
def test_shared_options_have_one_help_text(option):
    """Every command (and subcommand) with the option shows the same help line for it."""
    seen: dict[str, str] = {}
    for name in COMMANDS:
        cmd = cli.get_command(None, name)
        subs = list(getattr(cmd, "commands", {}).values()) or [cmd]
        for c in subs:
            for p in c.params:
                if option in getattr(p, "opts", ()):
                    # --config names what the file holds: the shape of its help is shared
                    seen[c.name] = p.help if option != "--config" else p.help.split(" of ")[0]
    assert seen and len(set(seen.values())) == 1, seen


# -------------------------------------------------------------------------------- help without numpy
def test_help_imports_no_numeric_library():
    """--help of the group and of every command (and subcommand) in one fresh interpreter: after each,
    no numeric library (nor importlib.metadata, for the version) is in sys.modules.
    """
    script = f"""
import sys
from omotion.cli.main import cli, COMMANDS
heavy = {NUMERIC!r}
def check(args):
    try:
        cli(args, prog_name="omotion", standalone_mode=False)
    except SystemExit:
        pass
    bad = [m for m in heavy if m in sys.modules]
    if bad:
        print("IMPORTED", " ".join(args), bad)
        sys.exit(1)
check(["--help"])
for name in COMMANDS:
    check([name, "--help"])
    cmd = cli.get_command(None, name)
    for sub in getattr(cmd, "commands", {{}}):
        check([name, sub, "--help"])
print("OK", len(COMMANDS))
"""
    p = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": SRC},
        timeout=120,
    )
    assert p.returncode == 0 and "OK" in p.stdout, p.stdout + p.stderr


def test_version_still_works():
    import omotion

    p = _omotion("--version")
    assert p.returncode == 0 and p.stdout.strip() == f"omotion, version {omotion.__version__}"
    assert omotion.__version__ and omotion.__version__ != "None"


# ------------------------------------------------------------------------------------ ingest's rates
HEADER = """# omotion_format: 1
# device: O-Motion 9DOF AHRS
# serial: OM9-00421
# sample_rate_hz: 100
# acc_unit: g
# gyr_unit: dps
# mag_unit: uT
# start_time: 2026-03-14T10:22:05.120+03:00
# session: S012-rate
time_ms,acc_x,acc_y,acc_z,gyr_x,gyr_y,gyr_z,mag_x,mag_y,mag_z
"""


def _rows(n: int, period_ms: float, start_ms: float) -> list[str]:
    return [
        f"{start_ms + i * period_ms:.2f},0.0123,-0.0044,1.0012,0.12,-0.05,0.33,21.3,-3.2,-40.1"
        for i in range(n)
    ]


def test_ingest_says_the_rates_when_the_rate_changes(tmp_path):
    raw = tmp_path / "rate.txt"
    raw.write_text(HEADER + "\n".join(_rows(1200, 10.0, 0.0) + _rows(1000, 5.0, 12_000.0)) + "\n")
    r = _invoke("ingest", str(raw), "-o", str(tmp_path / "s"))
    assert r.exit_code == 0, r.output
    assert "rate changes: 200 Hz in part, 100 Hz (median) elsewhere" in r.output
    r = _invoke("ingest", str(raw), "-o", str(tmp_path / "s"), "--overwrite", "--json")
    out = json.loads(r.output)["outputs"][0]
    assert out["rates_hz"] == pytest.approx([100.0, 200.0]) and out["rate_hz"] == pytest.approx(100.0)
    # one rate: as before
    steady = tmp_path / "steady.txt"
    steady.write_text(HEADER + "\n".join(_rows(1200, 10.0, 0.0)) + "\n")
    r = _invoke("ingest", str(steady), "-o", str(tmp_path / "t"))
    assert r.exit_code == 0 and ", 100 Hz, " in r.output and "rate changes" not in r.output
