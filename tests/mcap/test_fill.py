"""The raw topics' one-pass record fill (``omotion.mcap._fill.fill_records``) writes the bytes of the
numpy code it replaced (``set_times`` and the field assignments, kept here as the reference), for
every record layout of the raw topics, any frame id, sequence numbers across 2**32, times across
the int32 seconds and before 1970, NaN and signed zeros.
"""

from __future__ import annotations

import numpy as np
import pytest

from omotion.mcap._fill import fill_records
from omotion.mcap.schemas import BODY, FRAME_ID, extra_body, record_dtype, set_times, template_records


def _times(rng: np.random.Generator, n: int) -> np.ndarray:
    kinds = [
        np.cumsum(rng.integers(1, 10**7, n)) + 1_773_000_000 * 10**9,
        np.arange(n, dtype=np.int64) * 999_999_999 + (2**31 - 3) * 10**9,  # across int32 seconds
        np.arange(n, dtype=np.int64) * 7 - 10**9 - n // 2,  # before 1970: floor division
        rng.integers(0, 2**63 - 1, n),
    ]
    return kinds[int(rng.integers(len(kinds)))]


def _values(rng: np.random.Generator, n: int, k: int) -> np.ndarray:
    v = rng.normal(size=(n, k)) * 10.0 ** rng.integers(-300, 300, size=(n, k))
    v[rng.random((n, k)) < 0.05] = np.nan
    v[rng.random((n, k)) < 0.05] = -0.0
    return v


@pytest.mark.parametrize("frame_id", [FRAME_ID, "", "a_longer_frame_name"])
@pytest.mark.parametrize("seed", range(4))
def test_imu_and_mag_records_equal_the_numpy_fill(frame_id, seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 500))
    t = _times(rng, n)
    seq0 = int(rng.choice([0, 12345, 2**32 - n // 2 - 1, 2**40]))
    gyr, acc, mag = (_values(rng, n, 3) for _ in range(3))
    imu = record_dtype(BODY["imu"], len(frame_id) + 1 if frame_id else 0)
    want = template_records(n, imu, 3, frame_id)
    set_times(want, t, seq0)
    want["orientation_covariance"][:, 0] = -1.0
    want["angular_velocity"] = gyr
    want["linear_acceleration"] = acc
    got = template_records(n, imu, 3, frame_id)
    fill_records(
        got, t, seq0, const=("orientation_covariance", -1.0), a=("angular_velocity", gyr),
        b=("linear_acceleration", acc),
    )  # fmt: skip
    assert got.tobytes() == want.tobytes()

    md = record_dtype(BODY["mag"], len(frame_id) + 1 if frame_id else 0)
    want = template_records(n, md, 4, frame_id)
    set_times(want, t, seq0)
    want["magnetic_field"] = mag * 1e-6
    got = template_records(n, md, 4, frame_id)
    got[:] = np.frombuffer(np.random.default_rng(9).bytes(got.nbytes), dtype=md)  # a reused buffer
    got[:] = template_records(n, md, 4, frame_id)
    fill_records(got, t, seq0, a=("magnetic_field", mag * 1e-6))
    assert got.tobytes() == want.tobytes()


def test_what_would_write_outside_the_records_is_refused():
    dt = np.dtype([("a", "<u8"), ("b", "<f8")])
    with pytest.raises(ValueError, match="not contiguous Message records"):
        fill_records(np.zeros(3, dtype=dt), np.arange(3), 0)
    imu = record_dtype(BODY["imu"], len(FRAME_ID) + 1)
    r = template_records(4, imu, 1)
    with pytest.raises(ValueError, match="not contiguous Message records"):
        fill_records(r[::2], np.arange(2), 0)
    with pytest.raises(ValueError, match="4 records, 3 times"):
        fill_records(r, np.arange(3), 0)
    with pytest.raises(ValueError, match=r"values of \[4, 5\] rows"):
        fill_records(
            r, np.arange(4), 0, a=("angular_velocity", np.zeros((4, 3))), b=("orientation", np.zeros((5, 3)))
        )
    with pytest.raises(ValueError, match="outside the payload"):
        fill_records(r, np.arange(4), 0, a=("linear_acceleration_covariance", np.zeros((4, 10))))
    with pytest.raises(ValueError, match="outside the payload"):
        fill_records(r, np.arange(4), 0, const=("seq", 1.0))


def test_any_field_widths_and_the_times_only():
    rng = np.random.default_rng(5)
    n = 40
    t = _times(rng, n)
    dt = record_dtype(extra_body(5), len(FRAME_ID) + 1)
    vals = _values(rng, n, 5)
    want = template_records(n, dt, 7)
    set_times(want, t, 3)
    want["values"] = vals
    got = template_records(n, dt, 7)
    fill_records(got, t, 3, a=("values", vals))
    assert got.tobytes() == want.tobytes()
    only = template_records(n, dt, 7)
    want = template_records(n, dt, 7)
    set_times(want, t, 3)
    fill_records(only, t, 3)
    assert only.tobytes() == want.tobytes()


def test_a_session_written_with_and_without_the_kernel_is_the_same_file(tmp_path, monkeypatch):
    """The writer takes the kernel only where numba is loaded; the numpy fill it falls back to writes
    the same file (a lower-rate magnetometer: NaN rows, so the mag topic's rows are selected).
    """
    from omotion.mcap import _topics, write_session
    from omotion.records import Recording, SessionInfo

    rng = np.random.default_rng(2)
    n = 9000
    mag = rng.normal(size=(n, 3)) * 40
    mag[rng.random(n) < 0.7] = np.nan
    rec = Recording(
        time_ns=1_773_000_000 * 10**9 + np.arange(n, dtype=np.int64) * 10_000_000,
        acc=rng.normal(size=(n, 3)),
        gyr=rng.normal(size=(n, 3)),
        mag=mag,
        info=SessionInfo(session="fill"),
    )
    fast = write_session(rec, tmp_path / "fast.mcap").read_bytes()
    monkeypatch.setattr(_topics, "_fill_records", lambda: None)
    slow = write_session(rec, tmp_path / "slow.mcap").read_bytes()
    assert fast == slow
    monkeypatch.undo()
    calls = []
    real = _topics._fill_records()
    assert real is not None  # numba is loaded in the tests: the kernel was taken above
    monkeypatch.setattr(_topics, "_fill_records", lambda: lambda *a, **k: (calls.append(1), real(*a, **k)))
    assert write_session(rec, tmp_path / "again.mcap").read_bytes() == fast and calls
