"""Calibration records of fixed simulated sessions, one per path through :func:`calibrate`, kept as
golden JSON to prove that the typed records (``MagMetrics``, ``AccCheck``, ``GyroCheck``) write the
same bytes as the string-keyed dictionaries they replaced (issue 10 item 6).

The files in ``tests/calibration/golden/`` were written by this script at commit ef87ffe (the last
commit with the dictionaries), before the typed records existed::

    PYTHONPATH=src python tests/calibration/golden_cases.py tests/calibration/golden

``tests/calibration/test_typed_records.py`` rebuilds every case with :func:`build` and compares
``Calibration.to_json()`` with the file byte for byte. Run the script again only when a change of
the bytes is intended, and say why in the commit.

Cases (calsim sweeps of 3,000 samples at 100 Hz unless said; the product simulator for ``acc_fitted``):

* ``self_fit``: a session fitted on its own (auto method, consistency check, adopted);
* ``with_sweep``: a session calibrated from a separate sweep (``session_norm_*`` metrics);
* ``no_rest``: no rest segment (gyroscope bias not estimated, accelerometer not checked: a warn);
* ``stored``: a planar session that cannot be fitted, the stored calibration of a sweep used
  (``session_coverage_pct``, ``mag_choice`` ``stored``);
* ``identity``: a sensor without hard or soft iron, where the fit does not beat the field as recorded;
* ``acc_fitted``: the paper protocol with a figure-8 sweep (accelerometer calibration fitted).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from calsim import make_sweep

from omotion.calibration import CalibrationParams, calibrate
from omotion.records import Calibration

GOLDEN = Path(__file__).with_name("golden")
NAMES = ("self_fit", "with_sweep", "no_rest", "stored", "identity", "acc_fitted")
P = CalibrationParams()


def _fixed(cal: Calibration) -> Calibration:
    """``cal`` with the version in its provenance fixed, so that a release does not change the bytes."""
    import dataclasses

    return dataclasses.replace(cal, provenance={**cal.provenance, "omotion": "golden"})


def build(name: str) -> Calibration:
    """The calibration record of case ``name`` (module docstring)."""
    if name == "self_fit":
        return _fixed(calibrate(make_sweep(3000, seed=21).recording, params=P))
    if name == "with_sweep":
        session = make_sweep(3000, seed=22, session="SIM-knee", noise_ut=0.5)
        sweep = make_sweep(3000, seed=23)
        return _fixed(calibrate(session.recording, sweep=sweep.recording, params=P))
    if name == "no_rest":
        return _fixed(calibrate(make_sweep(3000, seed=24, rest_s=0.0).recording, params=P))
    if name == "stored":
        stored = calibrate(make_sweep(3000, seed=25).recording, params=P)
        knee = make_sweep(3000, seed=26, planar=True, session="SIM-knee")
        return _fixed(
            calibrate(knee.recording, params=P, stored=stored, stored_info={"id": "20260310T060000Z-golden"})
        )
    if name == "identity":
        rec = make_sweep(3000, seed=27, offset_ut=(0.0, 0.0, 0.0), fitting=np.eye(3), noise_ut=0.6).recording
        return _fixed(calibrate(rec, params=P))
    if name == "acc_fitted":
        from omotion import simulation

        rec = simulation.simulate("paper-protocol", seed=2, device_seed=7)
        sweep = simulation.simulate("figure8", seed=3, device_seed=7)
        return _fixed(calibrate(rec, sweep=sweep, params=P))
    raise KeyError(name)


if __name__ == "__main__":
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else GOLDEN
    out.mkdir(parents=True, exist_ok=True)
    for n in NAMES:
        cal = build(n)
        (out / f"{n}.json").write_text(cal.to_json() + "\n", encoding="utf-8")
        print(n, cal.mag_choice.get("chosen"), cal.gate.verdict, len(cal.to_json()))
