"""The shared atomic-write helpers (``omotion._io``) and the unknown-key check
(``omotion.config.reject_unknown_keys``), and that the writers and parameter loaders use them."""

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
    from omotion.calibration import io as cal_io

    class _Cal:
        def to_json(self):
            return '{"x": 1}'

    target = tmp_path / "calibration.json"
    cal_io.save_calibration(_Cal(), target)
    assert target.read_text(encoding="utf-8") == '{"x": 1}\n'

    def boom(*_a, **_k):
        raise _Boom

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(_Boom):
        cal_io.save_calibration(_Cal(), target, overwrite=True)
    monkeypatch.undo()
    assert target.read_text(encoding="utf-8") == '{"x": 1}\n'
    assert _names(tmp_path) == ["calibration.json"]


# ------------------------------------------------------------------------------------------------
# reject_unknown_keys
# ------------------------------------------------------------------------------------------------


def test_reject_unknown_keys_accepts_known_and_empty():
    reject_unknown_keys({"a": 1, "b": 2}, ["a", "b", "c"], where="x.toml")
    reject_unknown_keys({}, ["a"], where=None)


@pytest.mark.parametrize("error", [ConfigError, FusionError, CalibrationError, ReportError])
def test_reject_unknown_keys_message_and_class(error):
    with pytest.raises(OmotionError) as info:
        reject_unknown_keys({"zeta": 1, "alpha_typo": 2, "b": 3}, ("c", "b", "a"), where="cfg.toml",
                            error=error, section="[gate]")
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
    with pytest.raises(ConfigError, match=r"unknown table\(s\) in calibration config: extra; "
                                          r"expected some of accelerometer, consistency, gate, magnetometer, "
                                          r"rest, store"):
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
