"""Property (issue 16): for random byte mutations of a small simulated raw export, ``omotion ingest``
exits 0, 1 or 2 with a message and never a traceback; what it accepts it reads back whole.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from omotion.cli.main import cli
from omotion.ingest import RawVariant, write_raw
from omotion.simulation import simulate

SETTINGS = settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    derandomize=True,  # a fixed sequence of examples: the suite is reproducible
)


@pytest.fixture(scope="module")
def export(tmp_path_factory) -> bytes:
    """A short simulated export (the simulator's shortest motion) as bytes."""
    from omotion.simulation.motions import MOTION_SPECS

    rec = simulate("rest", duration_s=MOTION_SPECS["rest"].min_duration_s, seed=3)
    path = write_raw(rec, tmp_path_factory.mktemp("sim") / "s.txt", RawVariant())
    return path.read_bytes()


# one mutation: (kind, position as a fraction of the file, payload)
mutations = st.lists(
    st.tuples(
        st.sampled_from(["flip", "insert", "delete", "replace", "truncate", "duplicate_line"]),
        st.floats(0.0, 1.0, allow_nan=False),
        st.binary(min_size=1, max_size=8)
        | st.sampled_from([b",", b";", b"\t", b"\n", b"\r\n", b"#", b"nan", b"1e999", b"\xff", b"\x00"]),
    ),
    min_size=1,
    max_size=6,
)


def _mutate(data: bytes, ops) -> bytes:
    b = bytearray(data)
    for kind, where, payload in ops:
        i = min(int(where * len(b)), max(len(b) - 1, 0))
        if kind == "flip" and b:
            b[i] ^= 1 << (payload[0] % 8)
        elif kind == "insert":
            b[i:i] = payload
        elif kind == "delete":
            del b[i : i + len(payload)]
        elif kind == "replace":
            b[i : i + len(payload)] = payload
        elif kind == "truncate":
            del b[i:]
        elif kind == "duplicate_line":
            s = b.rfind(b"\n", 0, i) + 1
            e = b.find(b"\n", i)
            e = len(b) if e < 0 else e + 1
            b[e:e] = b[s:e]
    return bytes(b)


@SETTINGS
@given(ops=mutations)
def test_mutated_export_gives_a_message_never_a_traceback(tmp_path, export, ops):
    raw = tmp_path / "m.txt"
    raw.write_bytes(_mutate(export, ops))
    out = tmp_path / "out"
    res = CliRunner().invoke(cli, ["ingest", str(raw), "-o", str(out), "--overwrite"])
    assert res.exit_code in (0, 1, 2), (res.exit_code, res.output)
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    assert "Traceback" not in res.output and "internal error" not in res.output, res.output
    if res.exit_code == 0:
        from omotion.ingest import read_session

        (mcap,) = Path(out).glob("*.mcap")
        back = read_session(mcap)
        assert len(back) >= 2 and back.qc.rows_kept == len(back)
    else:
        assert "Error: " in res.output
