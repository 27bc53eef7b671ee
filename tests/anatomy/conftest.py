"""Shared simulated two-segment sessions (module-scoped: the chain simulator takes seconds), and the
``omotion`` subprocess runner of the CLI tests (``from .conftest import omotion``).
"""

from __future__ import annotations

import os
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from omotion.simulation.chain import simulate_chain


@pytest.fixture(scope="session")
def leg():
    """A 110 s right leg (calibration, walking, sitting), typical sensors, default mountings (±30°)
    and soft tissue.
    """
    return simulate_chain(duration_s=110.0, seed=1)


@pytest.fixture(scope="session")
def leg_cal(leg):
    from omotion.anatomy import calibrate_joint

    return calibrate_joint(leg.recordings["thigh"], leg.recordings["shank"])


#: Length of the CLI tests' leg (test_cli_joint, test_segment_run), s.
CLI_LEG_S = 80.0


@pytest.fixture(scope="session")
def cli_leg():
    """The CLI tests' leg: 80 s, seed 1 (one simulation for both files)."""
    return simulate_chain(duration_s=CLI_LEG_S, seed=1)


def omotion(*args, store: Path, timeout: float = 900.0) -> subprocess.CompletedProcess:
    """``python -m omotion.cli.main ARGS`` as a process, with the device calibration store ``store``."""
    env = {**os.environ, "OMOTION_CALIBRATION_STORE": str(store)}
    return subprocess.run(
        [sys.executable, "-m", "omotion.cli.main", *map(str, args)],
        capture_output=True,
        text=True,
        env=env,
        timeout=timeout,
    )


def decode_vector3_stamped(path: Path, topic: str) -> tuple[np.ndarray, np.ndarray, str]:
    """(time_ns, (N, 3) vector, schema name) of a topic, parsed from the CDR bytes by hand."""
    t, v = [], []
    schema_name = ""
    with open(path, "rb") as f:
        for schema, _ch, msg in make_reader(f).iter_messages(topics=[topic]):
            schema_name = schema.name
            data = msg.data
            assert data[:4] == b"\x00\x01\x00\x00"  # CDR little endian
            sec, nsec, n = struct.unpack_from("<iII", data, 4)
            assert data[16 : 16 + n] == b"imu\x00"
            off = 4 + ((12 + n + 7) & ~7)
            v.append(struct.unpack_from("<3d", data, off))
            t.append(sec * 1_000_000_000 + nsec)
            assert msg.log_time == t[-1]
    return np.array(t, dtype=np.int64), np.array(v), schema_name
