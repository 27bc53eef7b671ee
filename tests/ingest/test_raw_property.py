"""Property-based tests (hypothesis) of the raw parser on random tables, decimal comma included."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from raw_helpers import START, START_NS

from omotion.conventions import DEG, STANDARD_GRAVITY
from omotion.ingest import RawVariant, read_raw, write_raw
from omotion.ingest.rawwrite import format_iso8601_ns, parse_iso8601_ns
from omotion.records import Recording, SessionInfo

SETTINGS = settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)

variants = st.builds(
    RawVariant,
    delimiter=st.sampled_from([",", ";", "\t"]),
    time_column=st.sampled_from(["time_ms", "timestamp_us"]),
    timestamp_us_start=st.integers(0, 2**32 - 1),
    mag_every=st.integers(1, 5),
    bom=st.booleans(),
    crlf=st.booleans(),
    trailing_blank_lines=st.integers(0, 3),
    extra_columns=st.booleans(),
).flatmap(
    lambda v: (
        st.sampled_from([v, RawVariant(**{**v.__dict__, "decimal_comma": True})])
        if v.delimiter == ";"
        else st.just(v)
    )
)


@st.composite
def tables(draw, min_rows=2):
    n = draw(st.integers(min_rows, 40))
    d = draw(st.integers(1, 8))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    scale = 10.0**d
    # values in the written units, exact at d decimals; within the O-Motion ranges (no saturation)
    acc = np.round(rng.uniform(-15, 15, (n, 3)) * scale) / scale
    gyr = np.round(rng.uniform(-1900, 1900, (n, 3)) * scale) / scale
    mag = np.round(rng.uniform(-200, 200, (n, 3)) * scale) / scale
    nan_rows = rng.random(n) < draw(st.sampled_from([0.0, 0.3]))
    mag[nan_rows] = np.nan
    # jittered (±0.1 %) increasing whole-microsecond times: no gap, no rate mismatch
    steps = rng.integers(9_990, 10_010, n - 1)
    t_us = np.concatenate([[0], np.cumsum(steps)])
    return d, acc, gyr, mag, t_us


@SETTINGS
@given(tab=tables(), v=variants)
def test_random_tables_round_trip(tmp_path, tab, v):
    d, acc, gyr, mag, t_us = tab
    v = RawVariant(**{**v.__dict__, "decimals": d})
    info = SessionInfo(
        session="prop", subject="Çağrı", start_time=START, start_time_ns=START_NS, nominal_rate_hz=100.0
    )
    rec = Recording(
        time_ns=START_NS + t_us * 1000, acc=acc * STANDARD_GRAVITY, gyr=gyr * DEG, mag=mag, info=info
    )
    p = write_raw(rec, tmp_path / "p.txt", v, overwrite=True)
    got = read_raw(p)
    np.testing.assert_array_equal(got.time_ns, rec.time_ns)
    np.testing.assert_array_equal(got.acc, rec.acc)
    np.testing.assert_array_equal(got.gyr, rec.gyr)
    exp_mag = mag.copy()
    exp_mag[np.arange(len(mag)) % v.mag_every != 0] = np.nan
    np.testing.assert_array_equal(got.mag, exp_mag)
    assert got.info.subject == "Çağrı"
    assert {f.kind for f in got.qc.findings} <= {"mag_lower_rate", "time_wrap"}


@SETTINGS
@given(tab=tables(min_rows=10), decimal_comma=st.booleans(), bad=st.data())
def test_random_bad_cells_are_located(tmp_path, tab, decimal_comma, bad):
    """A non-numeric token in a random acc/gyr cell: exactly that row is skipped, at its line."""
    d, acc, gyr, mag, t_us = tab
    n = len(t_us)
    delim = ";" if decimal_comma else ","
    lines = [
        "# sample_rate_hz: 100",
        delim.join(
            ["time_ms", "acc_x", "acc_y", "acc_z", "gyr_x", "gyr_y", "gyr_z", "mag_x", "mag_y", "mag_z"]
        ),
    ]
    for i in range(n):
        vals = [f"{t_us[i] / 1000:.3f}"] + [f"{x:.{d}f}" for x in (*acc[i], *gyr[i])]
        vals += ["" if np.isnan(x) else f"{x:.{d}f}" for x in mag[i]]
        if decimal_comma:
            vals = [s.replace(".", ",") for s in vals]
        lines.append(delim.join(vals))
    row = bad.draw(st.integers(0, n - 1))
    col = bad.draw(st.integers(1, 6))
    token = bad.draw(st.sampled_from(["x", "1..2", "--3", "0x1F", "é"]))
    fields = lines[2 + row].split(delim)
    fields[col] = token
    lines[2 + row] = delim.join(fields)
    p = tmp_path / "b.txt"
    p.write_text("\n".join(lines) + "\n", encoding="utf-8")
    got = read_raw(p, max_bad_row_fraction=1.0)
    (f,) = got.qc.by_kind("non_numeric")
    assert f.lines == (3 + row,)
    assert len(got) == n - 1
    keep = np.arange(n) != row
    np.testing.assert_array_equal(got.acc, acc[keep] * STANDARD_GRAVITY)


@settings(max_examples=200, deadline=None)
@given(t=st.integers(-(2**62), 2**62), offset_min=st.integers(-14 * 60, 14 * 60))
def test_iso8601_round_trip(t, offset_min):
    text = format_iso8601_ns(t, offset_min * 60)
    ns, has_tz = parse_iso8601_ns(text)
    assert has_tz and ns == t
