"""omotion._spill (issue 15 item 1): arrays in memory or, above a size, in an unlinked shared file
mapping whose pages can leave the process without losing data; the release acts on its own mappings
only (on a private mapping, ``MADV_DONTNEED`` would throw away what was written).
"""

from __future__ import annotations

import mmap

import numpy as np
import pytest

from omotion import _spill
from smaps_helpers import resident_kb


@pytest.fixture
def spill_dir(tmp_path, monkeypatch):
    monkeypatch.setattr(_spill, "SPILL_DIR", str(tmp_path))
    return tmp_path


def test_below_the_size_in_memory_above_in_a_nameless_file(spill_dir, monkeypatch):
    small = _spill._Store({"a": ((1000, 3), np.dtype(np.float64))})
    assert not small.spilled and _spill._mapping(small.arrays["a"]) is None
    monkeypatch.setattr(_spill, "SPILL_BYTES", 1000)
    big = _spill._Store(
        {"a": ((1000, 3), np.dtype(np.float64)), "z": ((10,), np.dtype(np.int8))}, zeros=("z",)
    )
    assert big.spilled and isinstance(big.arrays["a"].base, mmap.mmap)
    assert list(spill_dir.iterdir()) == []  # unlinked at creation
    assert not big.arrays["z"].any()  # a sparse file reads as zeros


def test_released_rows_keep_their_values(spill_dir, monkeypatch):
    monkeypatch.setattr(_spill, "SPILL_BYTES", 0)
    st = _spill._Store({"a": ((200_000, 4), np.dtype(np.float64))})
    a = st.arrays["a"]
    want = np.random.default_rng(1).standard_normal(a.shape)
    a[:] = want
    st.release(0, 100_000)
    _spill.release_rows(a[50_000:], 10, 140_000)  # a view: its rows, page-aligned inward
    _spill.release_rows(a)
    assert np.array_equal(a, want)


def test_release_leaves_arrays_not_its_own_alone(tmp_path):
    # a private (copy-on-write) mapping: MADV_DONTNEED would drop the written values; not ours
    path = tmp_path / "x.npy"
    np.save(path, np.zeros((100_000, 3)))
    m = np.load(path, mmap_mode="c")
    m[:] = 7.0
    _spill.release_rows(m)
    assert (m == 7.0).all()
    mem = np.full((100_000, 3), 3.0)
    _spill.release_rows(mem)
    _spill.rest(mem)  # in memory: not registered, nothing to release
    _spill.release_resting()
    assert (mem == 3.0).all()


def test_an_online_filters_blocks_drop_the_rows_they_read(spill_dir, monkeypatch):
    from types import SimpleNamespace

    monkeypatch.setattr(_spill, "SPILL_BYTES", 0)
    a = _spill._Store({"a": ((300_000, 3), np.dtype(np.float64))}).arrays["a"]
    a[:] = 1.5
    mm = _spill._mapping(a)
    resident = lambda: resident_kb(np.frombuffer(mm, np.uint8).__array_interface__["data"][0])  # noqa: E731
    full = resident()
    inputs = SimpleNamespace(acc=a, gyr=a[:, :2], mag=None)
    _spill.done_with_rows(inputs, 1000, 2000, first=True)  # the first block: every row
    assert resident() < full // 10
    _ = a[:100_000].sum()  # a later block reads its rows back
    back = resident()
    _spill.done_with_rows(inputs, 0, 100_000)
    assert resident() < back and (a == 1.5).all()


def test_a_full_disk_is_an_error_before_the_work_not_a_sigbus(tmp_path):
    """On a 2 MB tmpfs, an 8 MB spill: refused at creation with the folder and what it needs (a
    sparse file would be given its blocks as the arrays are written, and the first write past the
    disk's end would kill the process with SIGBUS). In a subprocess: a SIGBUS there is a failure here.
    """
    import shutil
    import subprocess
    import sys

    d = tmp_path / "disk"
    d.mkdir()
    if shutil.which("mount") is None:
        pytest.skip("no mount command: cannot make a small tmpfs")
    p = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(d)], capture_output=True, text=True
    )
    if p.returncode != 0:
        pytest.skip(f"cannot mount a 2 MB tmpfs here ({p.stderr.strip() or p.returncode}): needs root")
    try:
        code = (
            "import numpy as np\n"
            "from omotion import _spill\n"
            "from omotion.errors import OmotionError\n"
            f"_spill.SPILL_DIR = {str(d)!r}; _spill.SPILL_BYTES = 0\n"
            "try:\n"
            "    st = _spill._Store({'a': ((1_000_000,), np.dtype(np.float64))})\n"
            "    st.arrays['a'][:] = 1.0\n"
            "    print('WROTE')\n"
            "except OmotionError as exc:\n"
            "    print('REFUSED', exc)\n"
        )
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, (r.returncode, r.stderr)  # -7 is SIGBUS
        assert r.stdout.startswith("REFUSED"), r.stdout
        assert "no room for a temporary file" in r.stdout and str(d) in r.stdout and "TMPDIR" in r.stdout
        assert "8 MB free" in r.stdout
        assert list(d.iterdir()) == []
    finally:
        subprocess.run(["umount", "-l", str(d)], capture_output=True)


def test_released_behind_keeps_the_values_of_a_kernel_reading_and_writing(spill_dir, monkeypatch):
    """A GIL-free numba kernel reads two spilled arrays and writes three while a helper thread drops
    their pages every 0.1 ms: the same values as in memory, and at the end the pages are out.
    """
    from omotion.fusion import _smoother_kernels as K

    rng = np.random.default_rng(2)
    n = 400_000
    acc, mag = rng.standard_normal((n, 3)), 40 * rng.standard_normal((n, 3))
    mag[::7] = np.nan
    want = np.empty(n), np.empty(n), np.empty(n, dtype=np.bool_)
    K.mag_ref_kernel(acc, mag, *want)
    monkeypatch.setattr(_spill, "SPILL_BYTES", 0)
    f8, b1 = np.dtype(np.float64), np.dtype(np.bool_)
    st = _spill._Store(
        {"acc": ((n, 3), f8), "mag": ((n, 3), f8), "mn": ((n,), f8), "dip": ((n,), f8), "ok": ((n,), b1)}
    )
    a = st.arrays
    a["acc"][:], a["mag"][:] = acc, mag
    st.release(0, n)
    for _ in range(3):
        with _spill.released_behind(*a.values(), None, np.zeros(3), period_s=1e-4):
            K.mag_ref_kernel(a["acc"], a["mag"], a["mn"], a["dip"], a["ok"])
        for got, w in zip((a["mn"], a["dip"], a["ok"]), want, strict=True):
            assert np.array_equal(got.view(np.uint8), w.view(np.uint8))
        assert np.array_equal(a["acc"], acc) and np.array_equal(a["mag"].view(np.uint8), mag.view(np.uint8))
    st.release(0, n)  # what the comparisons read
    mm = _spill._mapping(a["acc"])
    with _spill.released_behind(a["acc"]):
        _ = a["acc"].sum()
    assert resident_kb(np.frombuffer(mm, np.uint8).__array_interface__["data"][0]) < 64 * 4  # a few pages
    with _spill.released_behind(np.ones(3)):  # nothing spilled: no thread, nothing done
        pass
