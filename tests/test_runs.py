"""Runs that cannot mix (issue 16, item 3): real ``omotion`` processes racing for one output folder,
``kill -9`` at seeded random points then a rerun, outputs checked against the sha256 in run.json,
``--overwrite`` removing the previous run's outputs, and every command refusing to write over an input.

Fixtures come from the simulator (10 s at 50 Hz); the runs use one filter and no PDF where the PDF is not
the point, to keep the subprocess tests short.
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

pytest.importorskip("omotion.fusion.api", reason="fusion stage not in the tree yet")

import omotion  # noqa: E402
from omotion._io import _TEMP_RE, LOCK_NAME, folder_lock  # noqa: E402
from omotion.batch import RunOptions, run_session  # noqa: E402
from omotion.cli.main import cli  # noqa: E402
from omotion.errors import FolderLockedError, OutputExistsError  # noqa: E402
from omotion.ingest.rawwrite import write_raw  # noqa: E402
from omotion.mcap import (  # noqa: E402
    PARTIAL_SUFFIX,  # noqa: E402
    read_fused,
    read_session,
)
from omotion.simulation import save_truth, simulate  # noqa: E402

FAST = RunOptions(filters=("paper",), pdf=False)
FAST_ARGS = ("--filter", "paper", "--no-pdf")
SESSIONS = {"A": "RUN-A", "B": "RUN-B"}


@pytest.fixture(scope="module", autouse=True)
def frozen_configs(tmp_path_factory):
    """A private copy of configs/ (the run key hashes them; another process may edit the shared ones)."""
    from omotion.config import config_dir

    d = tmp_path_factory.mktemp("configs") / "configs"
    if config_dir().is_dir():
        shutil.copytree(config_dir(), d)
    else:
        d.mkdir()
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("OMOTION_CONFIG_DIR", str(d))
        yield d


@pytest.fixture(scope="module")
def raws(tmp_path_factory) -> dict[str, Path]:
    """Two simulated raw exports (with truth sidecars) of two different sessions."""
    d = tmp_path_factory.mktemp("raw")
    out = {}
    for i, (k, session) in enumerate(SESSIONS.items()):
        rec = simulate("arm-raise", duration_s=10.0, sample_rate_hz=50.0, seed=10 + i, session=session)
        p = write_raw(rec, d / f"{session}.txt")
        save_truth(rec, p)
        out[k] = p
    return out


def _env() -> dict[str, str]:
    env = dict(os.environ)
    src = str(Path(omotion.__file__).resolve().parents[1])
    env["PYTHONPATH"] = src + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def _spawn(*args) -> subprocess.Popen:
    """A real ``omotion`` process (its pid is the Python process running the command)."""
    return subprocess.Popen(
        [sys.executable, "-c", "from omotion.cli.main import cli; cli()", *map(str, args)],
        env=_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def _manifest(out: Path) -> dict | None:
    try:
        return json.loads((out / "run.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def _finished(out: Path) -> bool:
    """run.json says ok and every output it lists has its recorded hash."""
    m = _manifest(out)
    if not m or m.get("status") != "ok" or not m.get("outputs"):
        return False
    return all((out / a).is_file() and _sha(out / a) == h for a, h in m["outputs"].items())


def _assert_one_clean_run(out: Path, session: str, *, extra: set[str] = frozenset()) -> dict:
    """The folder holds exactly one run's outputs: those run.json lists, with their hashes, all of
    ``session``; no temporary file, no lock file.
    """
    m = _manifest(out)
    assert m is not None and m["status"] == "ok", m
    names = set(os.listdir(out))
    assert names == set(m["outputs"]) | {"run.json"} | set(extra), names
    for a, h in m["outputs"].items():
        assert _sha(out / a) == h, a
    assert read_session(out / "session.mcap").info.session == session
    assert read_fused(out / "fused.mcap").recording.info.session == session
    assert session in (out / "report.html").read_text(encoding="utf-8")
    assert not [n for n in names if _is_temp(n) or n == LOCK_NAME]
    return m


def _cli(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


# --------------------------------------------------------------------------------------------------
# Two runs into one folder
# --------------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_concurrent_runs_into_one_folder_one_wins(raws, tmp_path):
    for round_, order in enumerate((("A", "B"), ("B", "A"))):
        out = tmp_path / f"race{round_}"
        procs = {k: _spawn("run", raws[k], "-o", out, *FAST_ARGS) for k in order}
        res = {k: (p.wait(timeout=600), p.stdout.read(), p.stderr.read()) for k, p in procs.items()}
        ok = [k for k, r in res.items() if r[0] == 0]
        assert len(ok) == 1, res
        win = ok[0]
        lose = next(k for k in res if k != win)
        code, _, err = res[lose]
        assert code == 1, res[lose]
        assert "output folder is in use by another omotion run" in err
        assert f"pid {procs[win].pid}" in err and "Traceback" not in err
        m = _assert_one_clean_run(out, SESSIONS[win])
        assert m["input"] == raws[win].name
        # the loser's inputs into the finished folder: refused as a different run, folder unchanged
        with pytest.raises(OutputExistsError, match="outputs exist from a different run"):
            run_session(raws[lose], out, options=FAST)
        _assert_one_clean_run(out, SESSIONS[win])


def test_a_run_into_a_locked_folder_refuses_or_waits(raws, tmp_path):
    """A holder in another process: the run is refused at once with its pid, touching nothing; with
    wait it starts when the holder is gone; a holder killed with -9 blocks nobody.
    """
    out = tmp_path / "locked"
    out.mkdir()
    code = (
        "import sys; from omotion._io import folder_lock\n"
        "with folder_lock(sys.argv[1], command='holder'):\n"
        "    print('locked', flush=True); sys.stdin.readline()\n"  # held until its stdin closes
    )

    def start_holder() -> subprocess.Popen:
        h = subprocess.Popen(
            [sys.executable, "-c", code, str(out)],
            env=_env(),
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        assert h.stdout.readline().strip() == "locked"
        return h

    holder = start_holder()
    t0 = time.monotonic()
    with pytest.raises(FolderLockedError) as info:
        run_session(raws["A"], out, options=FAST)
    assert time.monotonic() - t0 < 5  # at once (the holder's pid is read within ms)
    assert f"pid {holder.pid}" in str(info.value) and "(holder)" in str(info.value)
    assert os.listdir(out) == [LOCK_NAME]  # nothing written, nothing removed
    r = run_session(raws["A"], out, options=FAST, raise_errors=False)  # batch mode: a failed row
    assert r.status == "failed" and f"pid {holder.pid}" in r.error and os.listdir(out) == [LOCK_NAME]
    threading.Timer(1.0, holder.stdin.close).start()  # the holder finishes in 1 s
    t1 = time.monotonic()
    with folder_lock(out, wait=True):  # blocks until then
        assert time.monotonic() - t1 > 0.5
    holder.wait(timeout=60)
    # a holder killed with -9 leaves its lock file, which blocks nobody
    holder = start_holder()
    os.kill(holder.pid, signal.SIGKILL)
    holder.wait(timeout=60)
    assert json.loads((out / LOCK_NAME).read_text())["pid"] == holder.pid  # stale file, dead holder
    r = run_session(raws["A"], out, options=FAST)
    assert r.ok
    _assert_one_clean_run(out, SESSIONS["A"])


# --------------------------------------------------------------------------------------------------
# kill -9, then the same run again
# --------------------------------------------------------------------------------------------------


def _is_temp(name: str) -> bool:
    """A file of an unfinished write: _io's temporary name, or a SessionWriter's ``.partial``."""
    return bool(_TEMP_RE.match(name)) or name.endswith(PARTIAL_SUFFIX)


def _kill_when_temp_file(p: subprocess.Popen, out: Path) -> bool:
    """Kill ``p`` the moment one of its unfinished files is in ``out``; False if it ended first."""
    while p.poll() is None:
        try:
            names = os.listdir(out)
        except FileNotFoundError:
            continue
        if any((_TEMP_RE.match(n) and f".{p.pid}." in n) or n.endswith(PARTIAL_SUFFIX) for n in names):
            os.kill(p.pid, signal.SIGKILL)
            p.wait()
            return True
    return False


@pytest.mark.slow
def test_kill_9_at_random_points_then_rerun(raws, tmp_path):
    rng = random.Random(16)
    # how long one run takes here, imports included (the kill points are spread over it)
    t0 = time.monotonic()
    p = _spawn("run", raws["A"], "-o", tmp_path / "reference", *FAST_ARGS)
    assert p.wait(timeout=600) == 0, p.stderr.read()
    duration = time.monotonic() - t0
    points = ["temp file"] + [rng.uniform(0.15, 0.95) * duration for _ in range(3)]
    temp_hits = 0
    for i, point in enumerate(points):
        out = tmp_path / f"killed{i}"
        for _attempt in range(3 if point == "temp file" else 1):
            shutil.rmtree(out, ignore_errors=True)
            p = _spawn("run", raws["A"], "-o", out, *FAST_ARGS)
            if point == "temp file":
                # the kill can land just after the file was renamed (a race the retries absorb)
                if _kill_when_temp_file(p, out) and [n for n in os.listdir(out) if _is_temp(n)]:
                    temp_hits += 1  # the leftover is there
                    break
            else:
                time.sleep(point)
                if p.poll() is None:
                    os.kill(p.pid, signal.SIGKILL)
                p.wait()
        finished = _finished(out)
        left = set(os.listdir(out)) if out.is_dir() else set()
        if not finished and left & {"session.mcap", "calibration.json", "fused.mcap", "report.html"}:
            # what the killed run left is not taken as good, nor as another run's to replace silently
            with pytest.raises(OutputExistsError, match="outputs exist from a different run"):
                run_session(raws["B"], out, options=FAST)
        # the same run again: no --overwrite needed; it runs unless the kill came after the end
        r = _cli("run", raws["A"], "-o", out, *FAST_ARGS, "--json")
        assert r.exit_code == 0, (point, r.output)
        assert json.loads(r.stdout)["skipped"] is finished, (point, sorted(left))
        _assert_one_clean_run(out, SESSIONS["A"])
    assert temp_hits == 1  # the leftover temporary file case was exercised


def test_interrupted_or_failed_run_marks_run_json_and_reruns(raws, tmp_path, monkeypatch):
    """A run stopped by Ctrl-C (or failing) says so in run.json; the same run then runs again
    without --overwrite and a different one is still refused.
    """
    from omotion import batch

    out = tmp_path / "intr"
    real = batch._pipeline

    def interrupted(src, out_, opts, key):
        (out_ / "session.mcap").write_bytes(b"partial")  # a first output, as if written
        raise KeyboardInterrupt

    monkeypatch.setattr(batch, "_pipeline", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_session(raws["A"], out, options=FAST)
    m = _manifest(out)
    assert m["status"] == "interrupted" and "session.mcap" in m["outputs"] and m["key"]
    monkeypatch.setattr(batch, "_pipeline", real)
    with pytest.raises(OutputExistsError, match="outputs exist from a different run"):
        run_session(raws["B"], out, options=FAST)
    r = run_session(raws["A"], out, options=FAST)
    assert r.ok and not r.skipped
    _assert_one_clean_run(out, SESSIONS["A"])


# --------------------------------------------------------------------------------------------------
# Outputs verified by their hashes; --overwrite removes the previous run's outputs
# --------------------------------------------------------------------------------------------------


def test_truncated_or_edited_output_reruns(raws, tmp_path, caplog):
    out = tmp_path / "t"
    assert not run_session(raws["A"], out, options=FAST).skipped
    assert run_session(raws["A"], out, options=FAST).skipped
    fused = out / "fused.mcap"
    fused.write_bytes(fused.read_bytes()[: fused.stat().st_size // 2])
    with (out / "report.html").open("a", encoding="utf-8") as fh:
        fh.write("<!-- edited -->")
    caplog.set_level("WARNING", logger="omotion.batch")
    r = run_session(raws["A"], out, options=FAST)  # no --overwrite: its own outputs
    assert r.ok and not r.skipped
    log = caplog.text
    assert "fused.mcap changed since the run wrote it" in log and "report.html changed" in log
    assert "session.mcap changed" not in log
    _assert_one_clean_run(out, SESSIONS["A"])
    (out / "calibration.json").unlink()
    caplog.clear()
    assert not run_session(raws["A"], out, options=FAST).skipped
    assert "calibration.json is missing" in caplog.text
    assert run_session(raws["A"], out, options=FAST).skipped
    _assert_one_clean_run(out, SESSIONS["A"])


@pytest.mark.slow
def test_overwrite_removes_the_previous_runs_outputs_only(raws, tmp_path, caplog):
    out = tmp_path / "o"
    first = run_session(
        raws["A"], out, options=RunOptions(filters=("paper",), pdf=True, pdf_engine="matplotlib")
    )
    assert first.ok and (out / "report.pdf").is_file()
    (out / "notes.txt").write_text("the clinician's own notes", encoding="utf-8")
    r = _cli("run", raws["B"], "-o", out, *FAST_ARGS)  # another session without --overwrite
    assert r.exit_code == 1 and "outputs exist from a different run" in r.output
    r = _cli("run", raws["B"], "-o", out, *FAST_ARGS, "--overwrite", "--json")
    assert r.exit_code == 0, r.output
    assert not (out / "report.pdf").exists()  # A's PDF does not stay beside B's outputs
    _assert_one_clean_run(out, SESSIONS["B"], extra={"notes.txt"})
    assert (out / "notes.txt").read_text(encoding="utf-8") == "the clinician's own notes"
    # a report.pdf no run.json lists is not omotion's to remove: kept, and said so
    (out / "report.pdf").write_bytes(b"%PDF-1.4 someone else's")
    caplog.set_level("WARNING", logger="omotion.batch")
    r = run_session(raws["A"], out, options=RunOptions(filters=("paper",), pdf=False, overwrite=True))
    assert r.ok and (out / "report.pdf").read_bytes() == b"%PDF-1.4 someone else's"
    assert "report.pdf was not written by omotion run; left as it is" in caplog.text
    _assert_one_clean_run(out, SESSIONS["A"], extra={"notes.txt", "report.pdf"})


# --------------------------------------------------------------------------------------------------
# An output is never an input, in every command
# --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def mcaps(raws, tmp_path_factory):
    d = tmp_path_factory.mktemp("mcaps")
    r = _cli("ingest", raws["A"], "-o", d)
    assert r.exit_code == 0, r.output
    session = d / f"{SESSIONS['A']}.mcap"
    fused = d / "fused.mcap"
    r = _cli("fuse", session, "--filter", "paper", "-o", fused)
    assert r.exit_code == 0, r.output
    return {"session": session, "fused": fused}


def _alias(target: Path, at: Path, how: str) -> Path:
    """``at`` made the same file as ``target``: the path itself, a hard link or a symlink."""
    if how == "same":
        return target
    at.parent.mkdir(parents=True, exist_ok=True)
    if how == "hardlink":
        os.link(target, at)
    else:
        at.symlink_to(target)
    return at


def _case(command: str, how: str, raws, mcaps, tmp: Path) -> tuple[list, Path, Path]:
    """(argv, the input, the output that is that input)."""
    if command == "ingest":
        # ingest writes OUT_DIR/<session>.mcap: make that name the input
        d = tmp / "ing"
        d.mkdir()
        name = f"{SESSIONS['A']}.mcap"
        if how == "same":
            src = d / name
            shutil.copy(raws["A"], src)
            return ["ingest", src, "-o", d, "--overwrite"], src, src
        src = tmp / "raw.txt"
        shutil.copy(raws["A"], src)
        return ["ingest", src, "-o", d, "--overwrite"], src, _alias(src, d / name, how)
    if command in ("calibrate", "fuse", "recover", "report", "report-pdf"):
        src = tmp / "in.mcap"
        shutil.copy(mcaps["fused" if command.startswith(("report", "recover")) else "session"], src)
        out = _alias(src, tmp / "links" / "out.mcap", how)
        argv = {
            "calibrate": ["calibrate", src, "-o", out],
            "fuse": ["fuse", src, "--filter", "paper", "-o", out],
            "recover": ["recover", src, "-o", out],
            "report": ["report", src, "-o", out],
            "report-pdf": ["report", src, "-o", tmp / "r.html", "--pdf", out, "--pdf-engine", "matplotlib"],
        }[command]
        return [*argv, "--overwrite"], src, out
    if command == "run":
        d = tmp / "runout"
        d.mkdir()
        if how == "same":  # a session MCAP run into its own folder
            src = d / "session.mcap"
            shutil.copy(mcaps["session"], src)
            return ["run", src, "-o", d, *FAST_ARGS, "--overwrite"], src, src
        src = tmp / "in.mcap"
        shutil.copy(mcaps["session"], src)
        return ["run", src, "-o", d, *FAST_ARGS, "--overwrite"], src, _alias(src, d / "fused.mcap", how)
    assert command == "batch"
    study = tmp / "study"
    study.mkdir()
    src = study / "a.txt"
    shutil.copy(raws["A"], src)
    out = _alias(src, tmp / "bout" / "study.csv", how)
    return ["batch", study, "-o", tmp / "bout", *FAST_ARGS[:2], "--no-pdf"], src, out


@pytest.mark.parametrize("how", ["same", "hardlink", "symlink"])
@pytest.mark.parametrize(
    "command", ["ingest", "calibrate", "fuse", "recover", "report", "report-pdf", "run", "batch"]
)
def test_an_output_that_is_an_input_is_refused(command, how, raws, mcaps, tmp_path):
    if command == "batch" and how == "same":
        pytest.skip("batch never takes a file under its output folder as an input (discover_sessions)")
    argv, src, out = _case(command, how, raws, mcaps, tmp_path)
    before = _sha(src)
    r = _cli(*argv)
    assert r.exit_code == 1, r.output
    assert "output would overwrite an input" in r.output and "even with --overwrite" in r.output
    assert f"output {out} is the input {src}" in r.output
    assert "Traceback" not in r.output
    assert _sha(src) == before  # the input is intact
    if how != "same":
        assert out.exists() and _sha(out) == before
