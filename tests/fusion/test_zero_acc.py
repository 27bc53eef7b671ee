"""An all-zero session (no gravity in any sample) is a clean FusionError, never an internal error."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from omotion.errors import FusionError
from omotion.fusion.api import fuse, prepare_inputs
from omotion.fusion.smoother import run_smoother
from omotion.mcap import write_session
from omotion.simulation import simulate


@pytest.fixture(scope="module")
def zero():
    r = simulate("rest", duration_s=3.0, seed=2)
    z = np.zeros_like(r.acc)
    return dataclasses.replace(r, acc=z, gyr=z.copy(), mag=z.copy())


@pytest.mark.parametrize("name", ["smoother", "madgwick", "paper"])
def test_fuse_refuses_all_zero_acc(zero, name):
    with pytest.raises(
        FusionError,
        match=r"accelerometer reads 0 in every sample.*expected gravity.*"
        r"found acc_x = acc_y = acc_z = 0 in all 300 samples",
    ):
        fuse(zero, filter=name)


def test_smoother_refuses_all_zero_acc_given_directly(zero):
    # inputs of a working sensor (prepare_inputs refuses a zero or tiny acc itself), then zeroed
    inputs = prepare_inputs(simulate("rest", duration_s=3.0, seed=2))
    inputs = dataclasses.replace(inputs, acc=np.zeros_like(inputs.acc))
    with pytest.raises(FusionError, match=r"reads 0 in every sample.*found \|acc\| = 0 in all 300"):
        run_smoother(inputs)


def test_cli_fuse_all_zero_session_exits_1_with_the_reason(zero, tmp_path):
    session = write_session(zero, tmp_path / "zero.mcap")
    env = {**os.environ, "OMOTION_CALIBRATION_STORE": str(tmp_path / "store")}
    exe = Path(sys.executable).with_name("omotion")
    p = subprocess.run(
        [str(exe), "fuse", str(session), "-o", str(tmp_path / "f.mcap")],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert p.returncode == 1, p.stderr
    assert "accelerometer reads 0 in every sample" in p.stderr and "expected gravity" in p.stderr
    assert "internal error" not in p.stderr and "ZeroDivisionError" not in p.stderr
    assert not (tmp_path / "f.mcap").exists()
