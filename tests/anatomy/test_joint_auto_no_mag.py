"""Automatic ``--no-mag`` for a joint: which magnetometer states switch the heading to the hinge, on the
chain simulator with calibrated, uncalibrated and disturbed magnetometers (real fusion, no mocks).
"""

from __future__ import annotations

import numpy as np
import pytest

from omotion.calibration import calibrate
from omotion.fusion import fuse
from omotion.jointrun import MAG_DISTURBED_MAX_FRACTION, auto_no_mag_reason, parse_joint
from omotion.simulation import simulate
from omotion.simulation.chain import simulate_chain
from omotion.simulation.sensor import MagDisturbance

KNEE = parse_joint("knee")


def _fused(leg) -> dict:
    out = {}
    for n in ("thigh", "shank"):
        sweep = simulate("figure8", seed=77, device_seed=leg.params["sensors"][n]["device_seed"])
        out[n] = fuse(leg.recordings[n], calibrate(leg.recordings[n], sweep=sweep), "ekf")
    return out


@pytest.fixture(scope="module")
def clean():
    return _fused(simulate_chain(duration_s=60.0, seed=1))


def test_calibrated_undisturbed_magnetometers_are_used(clean):
    assert auto_no_mag_reason(KNEE, {}, clean) == ""
    assert all(
        float(np.mean(o.flags["mag_disturbed"])) < MAG_DISTURBED_MAX_FRACTION / 10 for o in clean.values()
    )


def test_one_uncalibrated_magnetometer_is_enough(clean):
    why = auto_no_mag_reason(KNEE, {"shank": "calibration failed: too few field directions"}, clean)
    assert why == "sensor shank: magnetometer not calibrated (calibration failed: too few field directions)"
    # a sensor that is not the joint's does not count
    assert auto_no_mag_reason(KNEE, {"trunk": "no calibration"}, clean) == ""


def test_a_disturbed_field_switches_to_the_hinge():
    # a steel object near the leg for 30 s of 60 (the filter flags it on both sensors)
    leg = simulate_chain(
        duration_s=60.0, seed=1, disturbances=[MagDisturbance(25.0, 30.0, (30.0, -20.0, 10.0), 2.0)]
    )
    why = auto_no_mag_reason(KNEE, {}, _fused(leg))
    assert "sensor thigh: magnetic field disturbed on" in why and "sensor shank" in why, why
    assert f"more than {100 * MAG_DISTURBED_MAX_FRACTION:.0f} %" in why


@pytest.fixture(scope="module")
def disturbed_leg():
    return simulate_chain(
        duration_s=60.0, seed=1, disturbances=[MagDisturbance(25.0, 30.0, (30.0, -20.0, 10.0), 2.0)]
    )


def _cals(leg) -> dict:
    return {
        n: calibrate(
            leg.recordings[n],
            sweep=simulate("figure8", seed=77, device_seed=leg.params["sensors"][n]["device_seed"]),
        )
        for n in ("thigh", "shank")
    }


def test_fuse_for_joint_refuses_the_disturbed_field_of_the_joint_sensors_only(disturbed_leg):
    from omotion.jointrun import fuse_for_joint

    cals = _cals(disturbed_leg)
    other = simulate("arm-raise", duration_s=10.0, seed=5)
    recs = {**disturbed_leg.recordings, "trunk": other}
    calls = []

    def fuse_one(n, rec):
        calls.append((n, rec.mag is not None))
        return {"ekf": fuse(rec, cals.get(n), "ekf")}

    jf = fuse_for_joint(KNEE, recs, fuse_one)
    assert "sensor thigh: magnetic field disturbed on" in jf.no_mag_reason, jf.no_mag_reason
    # fused with the field, then the joint's two sensors again without it; the trunk keeps its field
    assert calls == [("thigh", True), ("shank", True), ("trunk", True), ("thigh", False), ("shank", False)]
    assert jf.recordings["thigh"].mag is None and jf.recordings["shank"].mag is None
    assert jf.recordings["trunk"].mag is not None
    assert list(jf.orientations) == ["thigh", "shank", "trunk"]
    # asked for: every sensor without its field, fused once, no automatic reason
    calls.clear()
    jf = fuse_for_joint(KNEE, recs, fuse_one, no_mag=True)
    assert jf.no_mag_reason == "" and all(not m for _, m in calls) and len(calls) == 3
    # a missing calibration is known before fusing: the joint's sensors are fused once, without it
    calls.clear()
    jf = fuse_for_joint(KNEE, recs, fuse_one, cal_errors={"shank": "no --calibration given"})
    assert jf.no_mag_reason.startswith("sensor shank: magnetometer not calibrated (no --calibration given)")
    assert calls == [("thigh", False), ("shank", False), ("trunk", True)]


def test_omotion_fuse_joint_switches_to_the_hinge_on_a_disturbed_field(disturbed_leg, tmp_path):
    # the rule `omotion run` applies, now `omotion fuse --joint` too (it only knew missing calibrations)
    from click.testing import CliRunner

    from omotion.cli.main import cli
    from omotion.mcap import read_multi_session, write_multi_session

    session = write_multi_session(disturbed_leg.recordings, tmp_path / "s.mcap", session="S")
    args = ["fuse", str(session), "--joint", "knee", "--filter", "ekf", "-o", str(tmp_path / "f.mcap")]
    for n, cal in _cals(disturbed_leg).items():
        (tmp_path / f"{n}.json").write_text(cal.to_json())
        args += ["--calibration", f"{n}={tmp_path / f'{n}.json'}"]
    r = CliRunner().invoke(cli, args)
    assert r.exit_code == 0, r.output
    assert "heading from the hinge (automatic --no-mag): sensor thigh: magnetic field disturbed" in r.output
    ms = read_multi_session(tmp_path / "f.mcap")
    assert ms.joints["knee"].no_mag and "disturbed" in ms.joints["knee"].no_mag_reason
