"""The shared atomic-write helpers (``omotion._io``) and the unknown-key check
(``omotion.config.reject_unknown_keys``), and that the writers and parameter loaders use them.
"""

from __future__ import annotations

import os
import stat
import zipfile

import pytest

from omotion._io import atomic_path, atomic_write
from omotion.config import reject_unknown_keys
from omotion.errors import CalibrationError, ConfigError, FusionError, OmotionError, ReportError


class _Boom(Exception):
    pass


def _names(folder):
    return sorted(p.name for p in folder.iterdir())


# ------------------------------------------------------------------------------------------------
# atomic_write / atomic_path
# ------------------------------------------------------------------------------------------------


def test_atomic_write_bytes_success(tmp_path):
    target = tmp_path / "out.bin"
    with atomic_write(target, "wb") as fh:
        fh.write(b"\x00\x01abc")
        # nothing at the target until the block is done; the temporary file is hidden beside it
        assert not target.exists()
        (tmp,) = [p for p in tmp_path.iterdir()]
        assert tmp.name.startswith(".out.bin.") and tmp.name.endswith(".tmp")
    assert target.read_bytes() == b"\x00\x01abc"
    assert _names(tmp_path) == ["out.bin"]


def test_atomic_write_text_matches_write_text(tmp_path):
    text = "µT line 1\nline 2\r\nend"
    ref = tmp_path / "ref.txt"
    ref.write_text(text, encoding="utf-8")
    target = tmp_path / "out.txt"
    with atomic_write(target, "w", encoding="utf-8") as fh:
        fh.write(text)
    assert target.read_bytes() == ref.read_bytes()
    # same permissions as a plain write (not mkstemp's 0o600)
    assert stat.S_IMODE(target.stat().st_mode) == stat.S_IMODE(ref.stat().st_mode)


def test_atomic_write_replaces_existing(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("old", encoding="utf-8")
    with atomic_write(target, "w", encoding="utf-8") as fh:
        fh.write("new")
    assert target.read_text(encoding="utf-8") == "new"
    assert _names(tmp_path) == ["out.txt"]


def test_atomic_write_exception_leaves_no_target_and_no_temp(tmp_path):
    target = tmp_path / "out.bin"
    with pytest.raises(_Boom), atomic_write(target) as fh:
        fh.write(b"half")
        raise _Boom
    assert not target.exists()
    assert _names(tmp_path) == []


def test_atomic_write_exception_keeps_previous_content(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("previous", encoding="utf-8")
    with pytest.raises(KeyboardInterrupt), atomic_write(target, "w", encoding="utf-8") as fh:
        fh.write("half")
        raise KeyboardInterrupt
    assert target.read_text(encoding="utf-8") == "previous"
    assert _names(tmp_path) == ["out.txt"]


def test_atomic_write_rejects_other_modes(tmp_path):
    for mode in ("a", "r+", "xb", "w+b"):
        with pytest.raises(ValueError, match="mode must be one of w, wb, wt"):
            with atomic_write(tmp_path / "x", mode):
                pass
    assert _names(tmp_path) == []


def test_atomic_write_missing_folder_raises_and_leaves_nothing(tmp_path):
    with pytest.raises(FileNotFoundError), atomic_write(tmp_path / "no" / "out.bin") as fh:
        fh.write(b"x")
    assert _names(tmp_path) == []


def test_atomic_path_success_and_failure(tmp_path):
    target = tmp_path / "t.zip"
    with atomic_path(target) as tmp:
        assert tmp.parent == tmp_path and tmp != target
        with zipfile.ZipFile(tmp, "w") as zf:
            zf.writestr("a.txt", "A")
    with zipfile.ZipFile(target) as zf:
        assert zf.read("a.txt") == b"A"
    with pytest.raises(_Boom), atomic_path(target) as tmp:
        tmp.write_bytes(b"garbage")
        raise _Boom
    with zipfile.ZipFile(target) as zf:
        assert zf.read("a.txt") == b"A"
    assert _names(tmp_path) == ["t.zip"]


def test_atomic_path_block_that_writes_nothing(tmp_path):
    target = tmp_path / "t.bin"
    with pytest.raises(FileNotFoundError), atomic_path(target):
        pass
    assert _names(tmp_path) == []


def test_temp_names_unique_per_call(tmp_path):
    target = tmp_path / "t.bin"
    with atomic_path(target) as a, atomic_path(target) as b:
        assert a != b
        a.write_bytes(b"a")
        b.write_bytes(b"b")
    # the outer block finishes last
    assert target.read_bytes() == b"a"
    assert _names(tmp_path) == ["t.bin"]


def test_writers_leave_no_temp_on_failure(tmp_path, monkeypatch):
    """A writer that fails half-way (here: the HTML writer) leaves neither the target nor a temp file."""
    from omotion.reports import html

    def boom(*_a, **_k):
        raise _Boom

    target = tmp_path / "r.html"
    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(_Boom):
        html.write_text_atomic(target, "<p>x</p>")
    assert _names(tmp_path) == []
    monkeypatch.undo()
    html.write_text_atomic(target, "<p>x</p>")
    assert target.read_text(encoding="utf-8") == "<p>x</p>"


def test_calibration_save_uses_atomic_write(tmp_path, monkeypatch):
    """``save_calibration`` used to leave ``<name>.part`` behind when the rename failed."""
    import numpy as np

    from omotion.calibration import io as cal_io
    from omotion.records import Calibration, GateResult

    cal = Calibration(mag=None, gyro_bias_rad_s=np.zeros(3), gate=GateResult("pass"))  # save validates it
    text = cal.to_json() + "\n"
    target = tmp_path / "calibration.json"
    cal_io.save_calibration(cal, target)
    assert target.read_text(encoding="utf-8") == text

    def boom(*_a, **_k):
        raise _Boom

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(_Boom):
        cal_io.save_calibration(cal, target, overwrite=True)
    monkeypatch.undo()
    assert target.read_text(encoding="utf-8") == text
    assert _names(tmp_path) == ["calibration.json"]


# ------------------------------------------------------------------------------------------------
# temporary names, leftovers of killed writers
# ------------------------------------------------------------------------------------------------


def _dead_pid() -> int:
    """The pid of a process that has run and been reaped (not reused within a test, in practice)."""
    import subprocess
    import sys

    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_temp_names_are_marked_and_parsed(tmp_path):
    from omotion._io import _TEMP_RE

    with atomic_path(tmp_path / "report.html") as tmp:
        m = _TEMP_RE.match(tmp.name)
        assert m and m["target"] == "report.html" and int(m["pid"]) == os.getpid()
        assert tmp.name.startswith(".report.html.omotion.")
        tmp.write_text("x")
    # a name too long for the suffix is shortened (still one file name, still recognised)
    long = "a" * 250 + ".mcap"
    with atomic_path(tmp_path / long) as tmp:
        assert len(tmp.name.encode()) < 255 and _TEMP_RE.match(tmp.name)
        tmp.write_text("y")
    assert (tmp_path / long).read_text() == "y"


def test_stale_temps_of_dead_writers_removed_live_and_foreign_kept(tmp_path):
    from omotion._io import remove_stale_temps

    dead = _dead_pid()
    names = {
        "dead": f".fused.mcap.omotion.{dead}.0.tmp",  # a killed writer's
        "legacy": f".fused.mcap.{dead}.3.tmp",  # a killed writer's, from before the mark
        "live": f".fused.mcap.omotion.{os.getpid()}.7.tmp",  # this process is alive
        "other": f".report.html.omotion.{dead}.1.tmp",  # another target's
        "foreign": f".fused.mcap.{dead}.tmp",  # not omotion's pattern
        "plain": "fused.tmp",
    }
    for n in names.values():
        (tmp_path / n).write_bytes(b"half")
    # the next atomic write of fused.mcap removes its dead writers' files only
    with atomic_write(tmp_path / "fused.mcap") as fh:
        fh.write(b"new")
    left = set(_names(tmp_path))
    assert names["dead"] not in left and names["legacy"] not in left
    assert {names["live"], names["other"], names["foreign"], names["plain"], "fused.mcap"} <= left
    # a whole-folder clean (what `omotion run` does under its lock): every dead writer's marked file
    removed = remove_stale_temps(tmp_path)
    assert [p.name for p in removed] == [names["other"]]
    assert names["live"] in _names(tmp_path) and names["foreign"] in _names(tmp_path)


def test_pid_alive():
    from omotion._io import pid_alive

    assert pid_alive(os.getpid()) and pid_alive(1)
    assert not pid_alive(_dead_pid()) and not pid_alive(0)


# ------------------------------------------------------------------------------------------------
# refuse_input_overwrite
# ------------------------------------------------------------------------------------------------


def test_refuse_input_overwrite_same_file_however_spelled(tmp_path, monkeypatch):
    from omotion._io import refuse_input_overwrite
    from omotion.errors import InputOverwriteError

    src = tmp_path / "s.mcap"
    src.write_bytes(b"recording")
    monkeypatch.chdir(tmp_path)
    hard = tmp_path / "hard.mcap"
    os.link(src, hard)
    sym = tmp_path / "sym.mcap"
    sym.symlink_to(src)
    for out, how in (
        (src, "the same path"),
        ("s.mcap", "the same path"),  # relative against absolute
        (tmp_path / "sub" / ".." / "s.mcap", "the same path"),
        (hard, "a hard link"),
        (sym, "a symbolic link"),
    ):
        (tmp_path / "sub").mkdir(exist_ok=True)
        with pytest.raises(InputOverwriteError) as info:
            refuse_input_overwrite([None, src], [tmp_path / "other.json", out])
        msg = str(info.value)
        assert "output would overwrite an input" in msg and "even with --overwrite" in msg
        assert f"output {out} is the input {src} ({how})" in msg
    # the input given as a link, the output as the file
    with pytest.raises(InputOverwriteError, match="symbolic link"):
        refuse_input_overwrite([sym], [src])
    # distinct files, absent outputs and options not given pass
    (tmp_path / "copy.mcap").write_bytes(src.read_bytes())
    refuse_input_overwrite([src, None], [tmp_path / "copy.mcap", tmp_path / "new.mcap", None])
    assert src.read_bytes() == b"recording"


# ------------------------------------------------------------------------------------------------
# folder_lock
# ------------------------------------------------------------------------------------------------


def test_folder_lock_refuses_a_second_holder_and_leaves_nothing(tmp_path):
    import json

    from omotion._io import LOCK_NAME, folder_lock, read_lock_holder
    from omotion.errors import FolderLockedError

    with folder_lock(tmp_path, command="omotion run a.txt -o x") as lock:
        assert lock == tmp_path / LOCK_NAME
        holder = read_lock_holder(tmp_path)
        assert holder["pid"] == os.getpid() and holder["command"] == "omotion run a.txt -o x"
        # flock is per open file: a second open, even in this process, is refused at once
        with pytest.raises(FolderLockedError) as info, folder_lock(tmp_path):
            pass
        msg = str(info.value)
        assert f"pid {os.getpid()}" in msg and "omotion run a.txt -o x" in msg and "--wait" in msg
        assert "in use by another omotion run" in msg
    assert _names(tmp_path) == []  # the lock file goes with the lock
    # a lock file left by a process that died does not block: the kernel dropped its lock
    (tmp_path / LOCK_NAME).write_text(json.dumps({"pid": _dead_pid(), "command": "omotion run"}))
    with folder_lock(tmp_path):
        assert read_lock_holder(tmp_path)["pid"] == os.getpid()
    assert _names(tmp_path) == []


# ------------------------------------------------------------------------------------------------
# reject_unknown_keys
# ------------------------------------------------------------------------------------------------


def test_reject_unknown_keys_accepts_known_and_empty():
    reject_unknown_keys({"a": 1, "b": 2}, ["a", "b", "c"], where="x.toml")
    reject_unknown_keys({}, ["a"], where=None)


@pytest.mark.parametrize("error", [ConfigError, FusionError, CalibrationError, ReportError])
def test_reject_unknown_keys_message_and_class(error):
    with pytest.raises(OmotionError) as info:
        reject_unknown_keys(
            {"zeta": 1, "alpha_typo": 2, "b": 3},
            ("c", "b", "a"),
            where="cfg.toml",
            error=error,
            section="[gate]",
        )
    exc = info.value
    assert type(exc) is error
    assert str(exc) == "cfg.toml: unknown key(s) in [gate]: alpha_typo, zeta; expected some of a, b, c"
    assert exc.where == "cfg.toml" and exc.expected == "some of a, b, c"


def test_reject_unknown_keys_default_class_noun_no_where():
    with pytest.raises(ConfigError) as info:
        reject_unknown_keys({"q": 1}, {"p"}, where=None, noun="parameter")
    assert type(info.value) is ConfigError
    assert str(info.value) == "unknown parameter(s): q; expected some of p"


def test_loaders_keep_their_error_class(tmp_path):
    """The three parameter loaders raise their own error type, in the shared format."""
    from dataclasses import dataclass

    from omotion.calibration import params_from_dict as cal_params
    from omotion.fusion.base import params_from_dict as fusion_params
    from omotion.reports.analysis import AnalysisParams, load_analysis_params

    @dataclass(frozen=True)
    class P:
        gain: float = 1.0

    assert fusion_params(P, {"gain": 2.0}).gain == 2.0
    with pytest.raises(FusionError, match=r"^f.toml: unknown parameter\(s\): gian; expected some of gain$"):
        fusion_params(P, {"gian": 2.0}, where="f.toml")

    with pytest.raises(ConfigError, match=r"unknown key\(s\) in \[rest\]: bogus; expected some of "):
        cal_params({"rest": {"bogus": 1}})
    with pytest.raises(
        ConfigError,
        match=r"unknown table\(s\) in calibration config: extra; "
        r"expected some of accelerometer, consistency, gate, magnetometer, "
        r"rest, store",
    ):
        cal_params({"extra": {}})
    from omotion.calibration.params import load_params

    cal_cfg = tmp_path / "cal.toml"
    cal_cfg.write_text("[gate]\nresidul_ut = 1.0\n", encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_params(cal_cfg)
    assert str(info.value).startswith(f"{cal_cfg}: unknown key(s) in [gate]: residul_ut; expected some of ")

    cfg = tmp_path / "reports.toml"
    cfg.write_text("[analysis]\nbogus_key = 1\n", encoding="utf-8")
    with pytest.raises(ReportError) as info:
        load_analysis_params(str(cfg))
    msg = str(info.value)
    assert "unknown key(s) in [analysis]: bogus_key" in msg
    first = sorted(f for f in AnalysisParams.__dataclass_fields__)[0]
    assert f"expected some of {first}" in msg


def test_tests_run_in_a_throwaway_home():
    """tests/conftest.py points HOME, the XDG folders and matplotlib's folder into a temp folder."""
    import tempfile
    from pathlib import Path

    home = Path.home()
    assert str(home).startswith(tempfile.gettempdir()) and home.name.startswith("omotion-test-home-")
    for var in ("XDG_CACHE_HOME", "XDG_CONFIG_HOME", "XDG_DATA_HOME", "MPLCONFIGDIR"):
        assert Path(os.environ[var]).is_relative_to(home), var
