"""Every failure a message (issue 16): OS errors, Ctrl-C, warnings, out-of-range and dead inputs, through
the real CLI (a subprocess where the process itself matters: signals, stderr, the exit code).
"""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from omotion.cli.main import cli
from omotion.ingest import RawVariant, write_raw

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "ingest"))
from raw_helpers import COLUMNS, HEADER, quantized_recording  # noqa: E402

SRC = str(Path(__file__).resolve().parents[2] / "src")
#: ``python -c CLI ...`` runs the real ``omotion`` entry point
CLI = "import sys; from omotion.cli.main import cli; cli(sys.argv[1:], prog_name='omotion')"


def _run(*args: str):
    return CliRunner().invoke(cli, list(args))


def _raw(tmp_path: Path, name: str = "a.txt", n: int = 50) -> Path:
    return write_raw(quantized_recording(n), tmp_path / name, RawVariant())


def _no_traceback(res) -> None:
    assert res.exception is None or isinstance(res.exception, SystemExit), res.exception
    assert "Traceback" not in res.output


def _subprocess(*args: str, **kw) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": SRC + os.pathsep + os.environ.get("PYTHONPATH", "")}
    return subprocess.Popen(
        [sys.executable, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        **kw,
    )


# ---------------------------------------------------------------- OS errors -> exit 1, path, what to do


def test_output_under_a_regular_file_is_enotdir(tmp_path):
    (tmp_path / "afile").write_text("x")
    out = tmp_path / "afile" / "sub"
    res = _run("ingest", str(_raw(tmp_path)), "-o", str(out))
    assert res.exit_code == 1
    assert f"Error: {out}: a part of the path is a file, not a folder (ENOTDIR)" in res.output
    assert "choose an output path" in res.output
    _no_traceback(res)


def test_output_under_sys_is_not_permitted(tmp_path):
    if not Path("/sys").is_dir():
        pytest.skip("no /sys on this system")
    res = _run("ingest", str(_raw(tmp_path)), "-o", "/sys/omotion-test-out")
    assert res.exit_code == 1
    assert "/sys/omotion-test-out" in res.output and "(EPERM)" in res.output
    _no_traceback(res)


def test_output_under_proc(tmp_path):
    if not Path("/proc/self").is_dir():
        pytest.skip("no /proc on this system")
    res = _run("ingest", str(_raw(tmp_path)), "-o", "/proc/omotion-test-out")
    assert res.exit_code == 1 and "Error: /proc/omotion-test-out:" in res.output
    _no_traceback(res)


def test_calibrate_output_under_a_regular_file(tmp_path):
    out = tmp_path / "out"
    assert _run("ingest", str(_raw(tmp_path, n=400)), "-o", str(out)).exit_code == 0
    (tmp_path / "afile").write_text("x")
    target = tmp_path / "afile" / "cal.json"
    res = _run("calibrate", str(out / "S012-knee-01.mcap"), "-o", str(target), "--force")
    assert res.exit_code == 1, res.output
    assert f"Error: {tmp_path / 'afile'}: exists and is not a folder (EEXIST)" in res.output
    _no_traceback(res)


def test_symlink_loop_input_is_not_reported_as_missing(tmp_path):
    (tmp_path / "l1").symlink_to(tmp_path / "l2")
    (tmp_path / "l2").symlink_to(tmp_path / "l1")
    res = _run("ingest", str(tmp_path / "l1"), "-o", str(tmp_path / "out"))
    assert res.exit_code == 1
    assert "cannot open the raw file: Too many levels of symbolic links" in res.output
    assert "found ELOOP" in res.output
    assert "not found" not in res.output
    _no_traceback(res)


def test_symlink_loop_as_output_folder(tmp_path):
    (tmp_path / "l1").symlink_to(tmp_path / "l2")
    (tmp_path / "l2").symlink_to(tmp_path / "l1")
    res = _run("ingest", str(_raw(tmp_path)), "-o", str(tmp_path / "l1"))
    assert res.exit_code == 1
    assert f"Error: {tmp_path / 'l1'}: a dangling or looping symbolic link (EEXIST)" in res.output
    _no_traceback(res)


def test_missing_input_folder(tmp_path):
    res = _run("ingest", str(tmp_path / "no" / "such.txt"), "-o", str(tmp_path / "out"))
    assert res.exit_code == 1 and "raw file not found" in res.output
    _no_traceback(res)


@pytest.fixture
def tmpfs(tmp_path):
    """A mount function for small tmpfs file systems under tmp_path (root only), unmounted after."""
    mounted: list[Path] = []

    def mount(name: str, options: str) -> Path:
        d = tmp_path / name
        d.mkdir()
        if os.geteuid() != 0:
            pytest.skip("mounting a tmpfs needs root")
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(d)], capture_output=True)
        if r.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here: {r.stderr.decode().strip()}")
        mounted.append(d)
        return d

    yield mount
    for d in mounted:
        subprocess.run(["umount", str(d)], check=False)


def test_disk_full_enospc_leaves_no_partial_file(tmp_path, tmpfs):
    small = tmpfs("small", "size=64k")
    raw = _raw(tmp_path, n=3000)  # a ~300 kB MCAP: does not fit
    res = _run("ingest", str(raw), "-o", str(small / "out"))
    assert res.exit_code == 1
    assert f"{small / 'out' / 'S012-knee-01.mcap'}: no space left on the device (ENOSPC)" in res.output
    assert "write the outputs elsewhere" in res.output
    assert list((small / "out").iterdir()) == []  # no partial file, no hidden temporary
    _no_traceback(res)


def test_read_only_folder_erofs(tmp_path, tmpfs):
    ro = tmpfs("ro", "ro,size=64k")
    res = _run("ingest", str(_raw(tmp_path)), "-o", str(ro / "out"))
    assert res.exit_code == 1
    assert f"{ro / 'out'}: read-only file system (EROFS)" in res.output
    _no_traceback(res)


# ---------------------------------------------------------------- Ctrl-C -> 130, what was left


def _interrupt_when(p: subprocess.Popen, ready, timeout_s: float = 60.0) -> str:
    """Send SIGINT to ``p`` once ``ready()`` is true; its stderr."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and p.poll() is None and not ready():
        time.sleep(0.01)
    assert p.poll() is None, "the command ended before it could be interrupted"
    p.send_signal(signal.SIGINT)
    return p.communicate(timeout=120)[1]


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)  # a background job may inherit SIGINT ignored


def test_ctrl_c_during_ingest_exits_130(tmp_path):
    row = "0.0123,-0.0044,1.0012,0.12,-0.05,0.33,21.3,-3.2,-40.1"
    rows = "".join(f"{10 * i}.00,{row}\n" for i in range(400_000))
    raw = tmp_path / "big.txt"
    raw.write_text(HEADER + COLUMNS + "\n" + rows)
    out = tmp_path / "out"
    p = _subprocess("-c", CLI, "ingest", str(raw), "-o", str(out), preexec_fn=_default_sigint)

    def reading() -> bool:  # ingest creates its output folder just before it reads the input
        return out.exists()

    err = _interrupt_when(p, reading)
    assert p.returncode == 130, err
    assert "Error: interrupted (Ctrl-C)" in err and "any file being written was removed" in err
    assert "Traceback" not in err
    assert not out.exists() or list(out.iterdir()) == []  # no partial MCAP, no hidden temporary


_WRITE_SCRIPT = """
import sys, time, click
from omotion._io import atomic_write
from omotion.cli import main

@click.command("write-test")
@click.argument("path")
def write_test(path):
    with atomic_write(path, "w") as fh:
        fh.write("half")
        fh.flush()
        click.echo("writing", err=True)
        time.sleep(60)

main.LazyGroup.get_command = lambda self, ctx, name: write_test
main.cli(sys.argv[1:], prog_name="omotion")
"""


def test_ctrl_c_while_writing_removes_the_partial_file(tmp_path):
    target = tmp_path / "out.txt"
    p = _subprocess("-c", _WRITE_SCRIPT, "write-test", str(target), preexec_fn=_default_sigint)
    err = _interrupt_when(p, lambda: any(f.name.endswith(".tmp") for f in tmp_path.iterdir()))
    assert p.returncode == 130 and "interrupted (Ctrl-C)" in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []  # neither the target nor its temporary


# ---------------------------------------------------------------- warnings only with -v

_WARN_SCRIPT = """
import sys, warnings, click
from omotion.cli import main

@click.command("warn-test")
def warn_test():
    warnings.warn("a library warning from /some/source/path.py", UserWarning)
    import numpy as np
    np.log(np.zeros(1))  # a numpy RuntimeWarning too
    click.echo("done")

main.LazyGroup.get_command = lambda self, ctx, name: warn_test
main.cli(sys.argv[1:], prog_name="omotion")
"""


@pytest.mark.parametrize("verbose", [False, True])
def test_python_warnings_reach_stderr_only_with_v(verbose):
    p = _subprocess("-c", _WARN_SCRIPT, *(["-v"] if verbose else []), "warn-test")
    out, err = p.communicate(timeout=60)
    assert p.returncode == 0 and out.strip() == "done"
    if verbose:
        assert "UserWarning: a library warning" in err and "RuntimeWarning: divide by zero" in err
        assert "warnings.warn(" not in err  # the message only, not the source line
    else:
        assert err == ""


def test_misaligned_file_through_the_cli_leaks_no_parser_warning(tmp_path):
    lines = write_raw(quantized_recording(300), tmp_path / "a.txt", RawVariant()).read_text().splitlines()
    first = next(i for i, s in enumerate(lines) if s.startswith("time_ms")) + 1
    shifted = lines[:first] + [s.replace(",", ",0.5,", 1) for s in lines[first:]]
    (tmp_path / "s.txt").write_text("\n".join(shifted) + "\n")
    p = _subprocess("-c", CLI, "ingest", str(tmp_path / "s.txt"), "-o", str(tmp_path / "o"))
    _, err = p.communicate(timeout=60)
    assert p.returncode == 1
    assert "rows do not match the column header row" in err and "found 11 fields" in err
    assert "Warning" not in err and "Traceback" not in err


# ---------------------------------------------------------------- inputs that used to give tracebacks


def test_start_time_in_year_9999(tmp_path):
    rec = quantized_recording(50)
    text = write_raw(rec, tmp_path / "a.txt", RawVariant()).read_text()
    (tmp_path / "a.txt").write_text(text.replace(rec.info.start_time, "9999-12-31T23:59:59+00:00"))
    res = _run("ingest", str(tmp_path / "a.txt"), "-o", str(tmp_path / "o"))
    assert res.exit_code == 1
    assert "start_time out of range; expected a date-time between 1677-09-22 and 2262-04-11" in res.output
    _no_traceback(res)


def test_all_zero_raw_file(tmp_path):
    body = "\n".join(f"{10 * i}.00,0,0,0,0,0,0,0,0,0" for i in range(200))
    (tmp_path / "z.txt").write_text(HEADER + COLUMNS + "\n" + body + "\n")
    res = _run("ingest", str(tmp_path / "z.txt"), "-o", str(tmp_path / "o"))
    assert res.exit_code == 1
    assert "the accelerometer reads 0 in every sample" in res.output and "in all 200 rows" in res.output
    _no_traceback(res)


def test_all_zero_session_through_fuse_is_a_message(tmp_path):
    from omotion.mcap import write_session

    rec = quantized_recording(300)
    z = np.zeros_like(rec.acc)
    rec = dataclasses.replace(rec, acc=z, gyr=z.copy(), mag=z.copy())
    write_session(rec, tmp_path / "z.mcap")
    res = _run("fuse", str(tmp_path / "z.mcap"), "-o", str(tmp_path / "f.mcap"))
    assert res.exit_code == 1 and "Error:" in res.output
    _no_traceback(res)
    assert not (tmp_path / "f.mcap").exists()


def test_info_with_one_bad_file_prints_the_good_ones(tmp_path, caplog):
    out = tmp_path / "out"
    assert _run("ingest", str(_raw(tmp_path)), "-o", str(out)).exit_code == 0
    good = out / "S012-knee-01.mcap"
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(good.read_bytes()[:3000])
    res = _run("info", str(good), str(bad), str(good))
    assert res.exit_code == 1
    assert res.stdout.count("session   S012-knee-01") == 2
    assert f"Error: {bad}" in res.stderr or "Error: bad.mcap" in res.stderr
    assert f"1 of 3 files could not be read: {bad}" in caplog.text
    _no_traceback(res)


def test_a_command_exits_with_the_collector_frozen(tmp_path):
    """Every command registers gc.freeze at exit (its finalization then skips full collections over
    the imported pipeline): a handler registered before the CLI runs after it and sees it frozen.
    """
    import subprocess
    import sys

    code = (
        "import atexit, gc; atexit.register(lambda: print('frozen', gc.get_freeze_count() > 0)); "
        "from omotion.cli.main import cli; cli(['simulate', '--list'], prog_name='omotion')"
    )
    cmd = [sys.executable, "-c", code]
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().endswith("frozen True")
