"""The sensor check before fusion (omotion.fusion.sensor_check): unit and axis mistakes refused with what
the data fit, correct sensors passed, sessions it cannot judge passed without a verdict.

The hostile inputs are made by code from simulated sessions with known truth: the gyroscope scaled by
π/180 or 180/π (°/s and rad/s confused), one axis's sign reversed, two axes swapped, the accelerometer
divided or multiplied by g (g and m/s² confused).
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from omotion.calibration.consistency import gyro_orientation
from omotion.conventions import STANDARD_GRAVITY
from omotion.errors import ConfigError, FusionError
from omotion.fusion.api import fuse
from omotion.fusion.sensor_check import SensorCheckParams, _turn, check_sensors, load_params, require_sensors
from omotion.simulation import simulate

DATA = Path(os.environ.get("OMOTION_DATA") or Path(__file__).resolve().parents[2] / ".." / "shared" / "data")
BROAD = DATA / "broad" / "data_hdf5"
CLI = "import sys; from omotion.cli.main import cli; cli(sys.argv[1:], prog_name='omotion')"
DEG = np.pi / 180.0


@pytest.fixture(scope="module")
def knee():
    return simulate("knee-flexion", duration_s=60.0, seed=1)


@pytest.fixture(scope="module")
def static():
    return simulate("static", seed=2)


def _with(rec, **arrays):
    return dataclasses.replace(rec, **arrays)


def _axes(rec, m):
    return _with(rec, gyr=np.asarray(rec.gyr) @ np.asarray(m, dtype=float).T)


# --------------------------------------------------------------------------------------------------
# correct sensors
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("motion", ["knee-flexion", "arm-raise", "static", "slow-rotation"])
@pytest.mark.parametrize("seed", [3, 4])
def test_correct_sensors_with_holds_are_measured_and_pass(motion, seed):
    duration = 90.0 if motion in ("knee-flexion", "arm-raise") else None
    chk = check_sensors(simulate(motion, seed=seed, duration_s=duration))
    assert chk.verdict == "ok", chk
    assert chk.informative_pairs >= 3
    assert chk.median_residual_deg < 5.0
    assert 0.95 < chk.gravity_g < 1.05


@pytest.mark.parametrize("motion", ["jog", "fast-rotation", "figure8", "rest", "paper-protocol"])
def test_sessions_without_paired_still_poses_are_not_refused(motion):
    """Continuous motion, one pose, or poses apart by less than ``min_turn_deg`` (the paper
    protocol's 80/85/89° steps): passed, judged or not.
    """
    chk = check_sensors(simulate(motion, seed=5))
    assert chk.verdict in ("inconclusive", "ok"), chk
    assert chk.problem is None


# --------------------------------------------------------------------------------------------------
# hostile inputs
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("factor", "words"),
    [(DEG, "°/s read as rad/s"), (1.0 / DEG, "rad/s read as °/s")],
)
def test_gyroscope_unit_confused_is_refused_with_the_unit(knee, factor, words):
    bad = _with(knee, gyr=np.asarray(knee.gyr) / factor)  # the reader's wrong conversion
    chk = check_sensors(bad)
    assert chk.verdict == "failed"
    assert words in chk.explanation
    assert chk.median_residual_deg > 40.0
    with pytest.raises(FusionError, match="sensor check: the gyroscope does not turn") as e:
        require_sensors(bad)
    assert words in str(e.value) and "gyr_unit" in str(e.value) and "found" in str(e.value)


@pytest.mark.parametrize(("motion", "axis"), [("arm-raise", 0), ("paper-protocol", 1), ("knee-flexion", 0)])
def test_one_gyroscope_axis_of_the_wrong_sign_is_refused_naming_it(motion, axis):
    """Seen where the session tilts about that axis between two still poses (a turn about the vertical,
    or out and back between two holds, tells nothing: ``slow-rotation`` passes with any sign).
    """
    rec = simulate(motion, seed=4, duration_s=90.0 if motion != "paper-protocol" else None)
    m = np.eye(3)
    m[axis, axis] = -1.0
    chk = check_sensors(_axes(rec, m))
    assert chk.verdict == "failed"
    assert chk.explanation == f"the gyroscope with the sign of gyr_{'xyz'[axis]} reversed"


def test_a_clipped_gyroscope_is_refused_saying_so(tmp_path):
    """A knee swing clipped at ±60 °/s (a device whose range is set lower than its profile's): the
    ingest's clipping finding is named as the cause, before the units and axes.
    """
    from omotion.ingest import read_raw, write_raw

    rec = simulate("knee-flexion", duration_s=60.0)
    lim = np.deg2rad(60.0)
    clipped = read_raw(write_raw(_with(rec, gyr=np.clip(np.asarray(rec.gyr), -lim, lim)), tmp_path / "S.txt"))
    (sat,) = clipped.qc.by_kind("saturation")
    with pytest.raises(FusionError, match="sensor check: the gyroscope does not turn") as e:
        require_sensors(clipped)
    assert f"it is saturated or clipped in {sat.count} samples" in str(e.value)
    # the same session unclipped passes
    assert check_sensors(read_raw(write_raw(rec, tmp_path / "R.txt"))).verdict == "ok"


def test_two_gyroscope_axes_swapped_is_refused(static):
    m = np.eye(3)[[1, 0, 2]]
    chk = check_sensors(_axes(static, m))
    assert chk.verdict == "failed"
    assert "its axes in the order yxz" in chk.explanation


@pytest.mark.parametrize(
    ("factor", "words"), [(1.0 / STANDARD_GRAVITY, "g read as m/s²"), (STANDARD_GRAVITY, "m/s² read as g")]
)
def test_accelerometer_unit_confused_is_refused(knee, factor, words):
    chk = check_sensors(_with(knee, acc=np.asarray(knee.acc) * factor))
    assert chk.verdict == "failed"
    assert words in chk.problem
    assert abs(chk.gravity_g - factor) < 0.05 * factor


def test_fuse_refuses_before_any_filter_runs(knee):
    bad = _with(knee, gyr=np.asarray(knee.gyr) * (1.0 / DEG))
    with pytest.raises(FusionError, match="sensor check"):
        fuse(bad, None, filter="madgwick")
    assert np.isfinite(fuse(knee, None, filter="madgwick").quat).all()


def test_a_wrong_gyroscope_in_continuous_motion_is_not_caught():
    """The limit, stated: without two still poses apart by a turn of gravity nothing is judged."""
    jog = simulate("jog", seed=5)
    chk = check_sensors(_with(jog, gyr=np.asarray(jog.gyr) / DEG))
    assert chk.verdict == "inconclusive"


# --------------------------------------------------------------------------------------------------
# the fast product against the reference integral; the config
# --------------------------------------------------------------------------------------------------


def _site_config(tmp_path, monkeypatch, text):
    """A site's config folder with only ``fusion/sensor_check.toml`` (``text``), in use."""
    site = tmp_path / "configs"
    (site / "fusion").mkdir(parents=True)
    (site / "fusion" / "sensor_check.toml").write_text(text)
    monkeypatch.setenv("OMOTION_CONFIG_DIR", str(site))


@pytest.mark.parametrize("n", [2, 3, 17, 1000, 4097])
def test_pairwise_turn_equals_the_prefix_scan(n):
    rng = np.random.default_rng(n)
    t = np.cumsum(rng.integers(9_000_000, 11_000_000, n)).astype(np.int64)
    w = rng.normal(0.0, 3.0, (n, 3))
    ref = gyro_orientation(t, w)[-1]
    got = _turn(t, w)
    assert min(np.abs(got - ref).max(), np.abs(got + ref).max()) < 1e-10


def test_disabled_by_a_site_config(tmp_path, monkeypatch, knee):
    from omotion.config import default_config_dir

    _site_config(tmp_path, monkeypatch, "enabled = false\n")
    assert not load_params().enabled
    assert check_sensors(_with(knee, gyr=np.asarray(knee.gyr) / DEG)).verdict == "off"
    monkeypatch.setenv("OMOTION_CONFIG_DIR", str(default_config_dir()))
    assert load_params() == SensorCheckParams()  # the shipped file equals the defaults


def test_a_typo_in_the_config_is_refused(tmp_path, monkeypatch):
    _site_config(tmp_path, monkeypatch, "enabeld = false\n")
    with pytest.raises(ConfigError, match="unknown key.*enabeld"):
        load_params()


def test_a_threshold_out_of_range_is_refused(tmp_path, monkeypatch):
    _site_config(tmp_path, monkeypatch, "max_residual_deg = -1\n")
    with pytest.raises(ConfigError, match="out of range.*found max_residual_deg = -1"):
        load_params()


def test_omotion_run_of_a_mislabelled_export_exits_1_with_the_unit(tmp_path):
    """As a user meets it: an export whose header says rad/s over °/s values."""
    env = {**os.environ, "OMOTION_CALIBRATION_STORE": str(tmp_path / "store")}
    raw = tmp_path / "raw"
    subprocess.run(
        [
            sys.executable,
            "-c",
            CLI,
            "simulate",
            "--motion",
            "knee-flexion",
            "--seed",
            "1",
            "--duration",
            "40",
            "-o",
            str(raw),
        ],
        check=True,
        capture_output=True,
        env=env,
    )
    src = next(raw.glob("*.txt"))
    text = src.read_text()
    assert "# gyr_unit: dps" in text
    bad = tmp_path / "mislabelled.txt"
    bad.write_text(text.replace("# gyr_unit: dps", "# gyr_unit: rad/s"))
    r = subprocess.run(
        [sys.executable, "-c", CLI, "run", str(bad), "-o", str(tmp_path / "out"), "--no-pdf"],
        capture_output=True,
        text=True,
        env=env,
    )
    assert r.returncode == 1, r.stderr
    assert "sensor check" in r.stderr and "°/s read as rad/s" in r.stderr
    assert not (tmp_path / "out" / "fused.mcap").exists()
    ok = subprocess.run(
        [sys.executable, "-c", CLI, "run", str(src), "-o", str(tmp_path / "ok"), "--no-pdf"],
        capture_output=True,
        text=True,
        env=env,
    )
    assert ok.returncode == 0, ok.stderr


# --------------------------------------------------------------------------------------------------
# real data
# --------------------------------------------------------------------------------------------------


@pytest.mark.skipif(not BROAD.is_dir(), reason="BROAD trials not found at ../shared/data/broad")
def test_no_broad_trial_is_refused():
    from omotion.ingest.broad import read_broad

    trials = sorted(BROAD.glob("*.hdf5"))
    assert len(trials) >= 10
    for p in trials:
        chk = check_sensors(read_broad(p))
        assert chk.verdict in ("ok", "inconclusive"), (p.name, chk)
        assert 0.97 < chk.gravity_g < 1.03, (p.name, chk)
