"""Adapters to third-party filters, for comparison in benchmarks and reports (extra ``compare``).

* ``vqf`` — VQF (Laidig & Seel 2023), ``vqf.VQF(Ts).updateBatch`` (C++), 9-D when a magnetometer is
  present, else 6-D. VQF's quaternion is already sensor → ENU, scalar-first (the convention omotion
  follows). Online form: VQF's complete state is handed over between calls (:class:`VqfState`).
* ``vqf-offline`` — ``vqf.offlineVQF`` (acausal; no online form).
* ``imufusion`` — x-io's Fusion AHRS (``imufusion.Ahrs``), set to ``CONVENTION_ENU`` so no frame
  conversion is needed; inputs converted to its units (gyroscope °/s, accelerometer g). Fusion has
  no batch API: one Python call per sample (slow; benchmark only).

Both libraries assume one fixed sample period: ``1 / FusionInputs.sample_rate_hz`` (the median);
a time gap is not represented. Magnetometer rows that are NaN are given as zeros to online VQF
(its "no sample" value); offline VQF (which filters the field over time) and Fusion (whose
``update_no_magnetometer`` resets the heading while it initialises) get the last sample held.
Without any magnetometer Fusion gets ``update_no_magnetometer``. The libraries are imported lazily; when
missing, a FusionError says ``pip install omotion[compare]``.
"""

from __future__ import annotations

import copy
import importlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..conventions import STANDARD_GRAVITY
from ..errors import FusionError
from ..records import Orientation
from ._common import has_heading, hold_last, orientation_from_quat
from .base import FilterSpec, FusionInputs, register
from .flags import FLAG_MAG_DISTURBED, FLAG_REST


def _require(module: str, filter_name: str) -> Any:
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise FusionError(
            f"the {filter_name!r} filter needs the Python package {module!r}",
            where=filter_name,
            expected="pip install omotion[compare]",
            found="not installed",
        ) from exc


@dataclass(frozen=True)
class VqfParams:
    """The main VQF parameters (VQF's own names in brackets; its defaults).

    Attributes
    ----------
    tau_acc_s : accelerometer low-pass time constant [tauAcc], s.
    tau_mag_s : magnetometer correction time constant [tauMag], s.
    motion_bias_estimation : bias estimation during motion [motionBiasEstEnabled].
    rest_bias_estimation : bias estimation at rest [restBiasEstEnabled].
    mag_dist_rejection : magnetic disturbance rejection [magDistRejectionEnabled].
    """

    tau_acc_s: float = 3.0
    tau_mag_s: float = 9.0
    motion_bias_estimation: bool = True
    rest_bias_estimation: bool = True
    mag_dist_rejection: bool = True

    def __post_init__(self) -> None:
        for name in ("tau_acc_s", "tau_mag_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not v > 0:
                raise FusionError(
                    "parameter must be a positive number", where=f"vqf.{name}", expected="> 0", found=repr(v)
                )

    def vqf_kwargs(self) -> dict[str, Any]:
        return {
            "tauAcc": float(self.tau_acc_s),
            "tauMag": float(self.tau_mag_s),
            "motionBiasEstEnabled": bool(self.motion_bias_estimation),
            "restBiasEstEnabled": bool(self.rest_bias_estimation),
            "magDistRejectionEnabled": bool(self.mag_dist_rejection),
        }


def _vqf_arrays(inputs: FusionInputs, heading: bool):
    gyr = np.ascontiguousarray(inputs.gyr, dtype=float)
    acc = np.ascontiguousarray(inputs.acc, dtype=float)
    mag = None
    if heading:
        mag = np.array(inputs.mag, dtype=float, order="C")  # a copy: rows with a NaN become zero
        mag[~np.isfinite(mag).all(axis=1)] = 0.0
    return gyr, acc, mag


def _vqf_orientation(name: str, inputs, out: dict, heading: bool, params) -> Orientation:
    q = out["quat9D"] if heading else out["quat6D"]
    flags = {FLAG_REST: np.asarray(out["restDetected"], dtype=bool)}
    if heading and "magDistDetected" in out:
        flags[FLAG_MAG_DISTURBED] = np.asarray(out["magDistDetected"], dtype=bool)
    diag = {}
    if "biasSigma" in out:
        diag["bias_sigma_rad_s"] = np.asarray(out["biasSigma"], dtype=float)
    return orientation_from_quat(
        name,
        inputs,
        np.asarray(q, dtype=float),
        heading_available=heading,
        gyro_bias_rad_s=np.asarray(out["bias"], dtype=float),
        flags=flags,
        diagnostics=diag,
        params=params,
    )


@dataclass(frozen=True)
class VqfState:
    """What VQF carries from one block to the next.

    Attributes
    ----------
    library_state : VQF's own complete state, as ``vqf.VQF.state`` gives it and takes it back (the
        fields of ``PyVQFState``: a name → array mapping defined by the library, not by omotion; it is
        handed back unchanged).
    ts : the sample period VQF was built with, s (that of the first block).
    heading : whether the run has a heading (decided by the first block).
    """

    library_state: Mapping[str, Any]
    ts: float
    heading: bool


def run_vqf_online(
    inputs: FusionInputs, params: VqfParams, state: VqfState | None = None
) -> tuple[Orientation, VqfState]:
    """VQF over ``inputs`` from ``state`` (None: a fresh start); the orientation and the state to continue
    with.
    """
    vqf = _require("vqf", "vqf")
    heading = has_heading(inputs, state)
    ts = float(state.ts) if state is not None else 1.0 / inputs.sample_rate_hz
    f = vqf.VQF(ts, **params.vqf_kwargs())
    if state is not None:
        f.state = copy.deepcopy(dict(state.library_state))
    gyr, acc, mag = _vqf_arrays(inputs, heading)
    out = f.updateBatch(gyr, acc, mag) if heading else f.updateBatch(gyr, acc)
    o = _vqf_orientation("vqf", inputs, out, heading, params)
    return o, VqfState(library_state=f.state, ts=ts, heading=heading)


def run_vqf(inputs: FusionInputs, params: VqfParams) -> Orientation:
    """VQF (online, with the ``vqf`` package) over the whole recording: its :class:`Orientation`."""
    return run_vqf_online(inputs, params, None)[0]


def run_vqf_offline(inputs: FusionInputs, params: VqfParams) -> Orientation:
    """VQF's offline form (``vqf.offlineVQF``, it filters forwards and backwards) over the whole recording."""
    vqf = _require("vqf", "vqf-offline")
    heading = has_heading(inputs)
    gyr, acc, _ = _vqf_arrays(inputs, False)
    mag = None
    if heading:
        # offline VQF filters the field over time: zero rows would be averaged in, so hold the last sample
        mag = np.ascontiguousarray(hold_last(inputs.mag)[0])
    out = vqf.offlineVQF(gyr, acc, mag, 1.0 / inputs.sample_rate_hz, params.vqf_kwargs())
    return _vqf_orientation("vqf-offline", inputs, out, heading, params)


@dataclass(frozen=True)
class ImufusionParams:
    """x-io Fusion AHRS settings (``imufusion.AhrsSettings``).

    Attributes
    ----------
    gain : algorithm gain (Fusion's ``gain``), dimensionless.
    gyroscope_range_dps : gyroscope range for overflow detection, °/s.
    acceleration_rejection_deg : acceleration rejection threshold, degrees (0 disables).
    magnetic_rejection_deg : magnetic rejection threshold, degrees (0 disables).
    recovery_trigger_period_s : rejection timeout, seconds (converted to samples).
    """

    gain: float = 0.5
    gyroscope_range_dps: float = 2000.0
    acceleration_rejection_deg: float = 10.0
    magnetic_rejection_deg: float = 10.0
    recovery_trigger_period_s: float = 5.0

    def __post_init__(self) -> None:
        for name in ("gain", "gyroscope_range_dps", "recovery_trigger_period_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not v > 0:
                raise FusionError(
                    "parameter must be a positive number",
                    where=f"imufusion.{name}",
                    expected="> 0",
                    found=repr(v),
                )


def run_imufusion(inputs: FusionInputs, params: ImufusionParams) -> Orientation:
    """x-io Fusion AHRS (``imufusion``) over the whole recording: its :class:`Orientation`."""
    imf = _require("imufusion", "imufusion")
    heading = has_heading(inputs)
    rate = float(inputs.sample_rate_hz)
    ahrs = imf.Ahrs()
    s = imf.AhrsSettings()
    s.convention = imf.CONVENTION_ENU
    s.gain = float(params.gain)
    s.gyroscope_range = float(params.gyroscope_range_dps)
    s.acceleration_rejection = float(params.acceleration_rejection_deg)
    s.magnetic_rejection = float(params.magnetic_rejection_deg)
    s.rejection_timeout = int(round(params.recovery_trigger_period_s * rate))
    s.sample_rate = int(round(rate))
    ahrs.set_settings(s)
    gyr = np.rad2deg(inputs.gyr)
    acc = inputs.acc / STANDARD_GRAVITY
    n = len(gyr)
    q = np.empty((n, 4))
    if heading:
        # hold the last field sample: Fusion's update_no_magnetometer zeroes the heading while it is
        # initialising, so interleaving it with magnetometer updates would keep resetting the heading
        mag = hold_last(inputs.mag)[0]
        for k in range(n):
            ahrs.update(gyr[k], acc[k], mag[k])
            q[k] = ahrs.get_quaternion()
    else:
        for k in range(n):
            ahrs.update_no_magnetometer(gyr[k], acc[k])
            q[k] = ahrs.get_quaternion()
    return orientation_from_quat("imufusion", inputs, q, heading_available=heading, params=params)


register(
    FilterSpec(
        name="vqf",
        run=run_vqf,
        params_type=VqfParams,
        description="VQF (Laidig & Seel 2023), C++ updateBatch [extra: compare]",
        run_online=run_vqf_online,
        state_type=VqfState,
    )
)
register(
    FilterSpec(
        name="vqf-offline",
        run=run_vqf_offline,
        params_type=VqfParams,
        description="offline (acausal) VQF [extra: compare]",
    )
)
register(
    FilterSpec(
        name="imufusion",
        run=run_imufusion,
        params_type=ImufusionParams,
        description="x-io Fusion AHRS (imufusion), ENU [extra: compare]",
    )
)
