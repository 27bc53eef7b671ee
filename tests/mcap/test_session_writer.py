"""SessionWriter: streaming in blocks of any size gives the samples of one write_session; a writer
killed (SIGKILL, in a real subprocess) after flush() leaves a file `omotion recover` salvages every
flushed sample from; the file only appears under its final name when complete.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from make_golden import build

from omotion.errors import McapFormatError, OutputExistsError
from omotion.mcap import PARTIAL_SUFFIX, SessionWriter, read_fused, read_metadata, read_session, write_session
from omotion.mcap import session as mcap_session
from omotion.mcap.session import extra_columns
from omotion.records import Recording, Truth

SRC = Path(__file__).resolve().parents[2] / "src"


def bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.uint64)


def part(rec: Recording, a: int, z: int) -> Recording:
    """Samples a:z of ``rec`` as a block (views, like a recorder's buffer)."""
    truth = None
    if rec.truth is not None:
        truth = Truth(rec.truth.quat[a:z], rec.truth.movement[a:z], rec.truth.source, rec.truth.params)
    return Recording(
        time_ns=rec.time_ns[a:z],
        acc=rec.acc[a:z],
        gyr=rec.gyr[a:z],
        mag=None if rec.mag is None else rec.mag[a:z],
        info=rec.info,
        truth=truth,
        extra={k: v[a:z] for k, v in rec.extra.items()},
    )


def assert_same_samples(got: Recording, want: Recording) -> None:
    assert np.array_equal(got.time_ns, want.time_ns)
    for name in ("acc", "gyr", "mag"):
        assert np.array_equal(bits(getattr(got, name)), bits(getattr(want, name))), name
    assert got.info == want.info and got.qc == want.qc
    assert set(got.extra) == set(want.extra)
    for k, v in want.extra.items():
        assert np.array_equal(got.extra[k], v), k
    assert (got.truth is None) == (want.truth is None)
    if want.truth is not None:
        assert np.array_equal(bits(got.truth.quat), bits(want.truth.quat))
        assert np.array_equal(got.truth.movement, want.truth.movement)
        assert got.truth.source == want.truth.source and got.truth.params == want.truth.params


def stream(rec: Recording, path: Path, cuts: list[int], flush_every: int = 0, **kw) -> Path:
    with SessionWriter(
        path,
        rec.info,
        with_mag=rec.mag is not None,
        extra_fields=extra_columns(rec.extra, len(rec), str(path)),
        with_truth=rec.truth is not None,
        **kw,
    ) as w:
        edges = [0, *sorted(cuts), len(rec)]
        for i, (a, z) in enumerate(zip(edges[:-1], edges[1:], strict=True)):
            w.append(part(rec, a, z))
            if flush_every and i % flush_every == 0:
                w.flush()
        w.set_qc(rec.qc)
    assert not w.partial_path.exists()
    return w.path


@settings(max_examples=15, deadline=None)
@given(
    name=st.sampled_from(["export_extra_columns", "sim_truth", "export_mag_lower_rate"]),
    cuts=st.lists(st.integers(0, 400), max_size=12),
    flush_every=st.integers(0, 3),
)
def test_streaming_in_any_blocks_gives_the_samples_of_write_session(
    tmp_path_factory, name, cuts, flush_every
):
    d = tmp_path_factory.mktemp("stream")
    rec, _ = build(name)
    old = mcap_session.CHUNK_TARGET_BYTES
    mcap_session.CHUNK_TARGET_BYTES = 20_000  # blocks of ~55 samples: many chunks, cuts inside them
    try:
        whole = read_session(write_session(rec, d / "whole.mcap"))
        streamed_path = stream(rec, d / "streamed.mcap", cuts, flush_every)
    finally:
        mcap_session.CHUNK_TARGET_BYTES = old
    for reader in ("fast", "plain"):
        assert_same_samples(read_session(streamed_path, reader=reader), whole)


def test_one_block_streamed_is_the_bytes_of_write_session(tmp_path):
    """Without flushes, blocks that are whole chunks give the same file as one append."""
    rec, kwargs = build("sim_truth")
    a = write_session(rec, tmp_path / "a.mcap")
    with SessionWriter(tmp_path / "b.mcap", rec.info, with_truth=True) as w:
        w.set_qc(rec.qc)
        w.append(rec, last=True)
    assert a.read_bytes() == w.path.read_bytes()


def test_orientations_go_through_the_writer(tmp_path):
    rec, kwargs = build("fused")
    p = write_session(rec, tmp_path / "f.mcap", **kwargs)
    with SessionWriter(tmp_path / "g.mcap", rec.info, with_truth=True, **kwargs) as w:
        for a in range(0, len(rec), 37):
            w.append(part(rec, a, a + 37))
        w.set_qc(rec.qc)
    one, many = read_fused(p), read_fused(w.path)
    assert_same_samples(many.recording, one.recording)
    for name, o in one.orientations.items():
        g = many.orientations[name]
        assert np.array_equal(bits(g.quat), bits(o.quat))
        assert np.array_equal(bits(g.euler_deg), bits(o.euler_deg))
        assert g.flags.keys() == o.flags.keys()
        assert all(np.array_equal(g.flags[k], o.flags[k]) for k in o.flags)
    assert np.array_equal(bits(many.mag_calibrated_ut), bits(one.mag_calibrated_ut))


def test_time_must_continue_across_blocks(tmp_path):
    rec, _ = build("export_default")
    with pytest.raises(McapFormatError, match="continue strictly increasing across blocks") as e:
        with SessionWriter(tmp_path / "s.mcap", rec.info) as w:
            w.append(part(rec, 0, 100))
            w.append(part(rec, 99, 200))
    assert "block 1 sample 0" in str(e.value)
    # nothing was flushed: no partial file is left, and no final file appears
    assert not (tmp_path / "s.mcap").exists() and not (tmp_path / ("s.mcap" + PARTIAL_SUFFIX)).exists()


def test_declared_channels_are_checked(tmp_path):
    rec, _ = build("export_default")
    with pytest.raises(McapFormatError, match="extra columns differ"):
        with SessionWriter(tmp_path / "s.mcap", rec.info, extra_fields=["temp_c"]) as w:
            w.append(part(rec, 0, 10))
    with pytest.raises(McapFormatError, match="without"):
        with SessionWriter(tmp_path / "t.mcap", rec.info, with_mag=False) as w:
            w.append(part(rec, 0, 10))
    with pytest.raises(McapFormatError, match="after the last block"):
        with SessionWriter(tmp_path / "u.mcap", rec.info) as w:
            w.append(part(rec, 0, 10), last=True)
            w.append(part(rec, 10, 20))


def test_caller_metadata_is_stored_and_the_writers_own_names_are_refused(tmp_path):
    rec, _ = build("export_default")
    with SessionWriter(tmp_path / "m.mcap", rec.info) as w:
        w.add_metadata("omotion.record", {"source": "emulator", "events": 2})  # before any sample
        w.append(rec)
        with pytest.raises(McapFormatError, match="owned by the session writer") as e:
            w.add_metadata("omotion.qc", {"rows_read": 0})
        assert "omotion.qc" in str(e.value)
        w.set_qc(rec.qc)
    meta = read_metadata(w.path)
    assert meta["omotion.record"] == {"source": "emulator", "events": 2}
    assert_same_samples(read_session(w.path), read_session(write_session(rec, tmp_path / "n.mcap")))


def test_partial_file_is_visible_until_close_and_never_clobbered(tmp_path):
    rec, _ = build("export_default")
    out = tmp_path / "s.mcap"
    w = SessionWriter(out, rec.info)
    w.append(part(rec, 0, 200))
    w.flush()
    assert w.partial_path.is_file() and not out.exists()
    with pytest.raises(OutputExistsError, match="omotion recover s.mcap.partial -o s.mcap"):
        SessionWriter(out, rec.info)
    w.append(part(rec, 200, 400))
    w.close()
    assert out.is_file() and not w.partial_path.exists()
    got, whole = read_session(out), read_session(write_session(rec, tmp_path / "w.mcap"))
    assert np.array_equal(got.time_ns, whole.time_ns) and np.array_equal(bits(got.acc), bits(whole.acc))
    assert got.qc.rows_kept == 400  # no set_qc: every sample counted as kept


_KILLED_WRITER = """
import sys, time
sys.path.insert(0, {tests!r})
from make_golden import build
from test_session_writer import part
from omotion.mcap import SessionWriter
rec, _ = build("sim_truth")
w = SessionWriter({path!r}, rec.info, with_truth=True)
w.append(part(rec, 0, 130))
w.flush()
w.append(part(rec, 130, 271))
w.flush()
print("flushed", 271, flush=True)
w.append(part(rec, 271, 300))  # appended, never flushed
time.sleep(60)
"""


def test_sigkill_after_flush_recovers_every_flushed_sample(tmp_path):
    out = tmp_path / "live.mcap"
    code = textwrap.dedent(_KILLED_WRITER).format(tests=str(Path(__file__).parent), path=str(out))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, env=env, text=True)
    try:
        line = proc.stdout.readline()
        assert line.split() == ["flushed", "271"], line
        proc.send_signal(signal.SIGKILL)
        assert proc.wait(timeout=30) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
    partial = out.with_name(out.name + PARTIAL_SUFFIX)
    assert partial.is_file() and not out.exists()
    omotion = Path(sys.executable).with_name("omotion")
    res = subprocess.run(
        [str(omotion), "recover", str(partial), "-o", str(out)], env=env, capture_output=True, text=True
    )
    assert res.returncode in (0, 3), res.stderr
    assert "traceback" not in (res.stdout + res.stderr).lower()
    rec, _ = build("sim_truth")
    got = read_session(out)
    assert len(got) >= 271
    assert np.array_equal(got.time_ns[:271], rec.time_ns[:271])
    assert np.array_equal(bits(got.acc[:271]), bits(rec.acc[:271]))
    assert np.array_equal(bits(got.gyr[:271]), bits(rec.gyr[:271]))
    assert np.array_equal(bits(got.truth.quat[:271]), bits(rec.truth.quat[:271]))
    assert got.info == rec.info
