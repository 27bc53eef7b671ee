"""The fast path of the paper's method: :func:`run_paper_online` (numba kernels, the state handed over)."""

from __future__ import annotations

from dataclasses import asdict, replace

import numpy as np

from ..._spill import release_rows
from ...conventions import EULER_SINGULAR_PITCH_DEG, STANDARD_GRAVITY
from ...records import Orientation
from .._common import has_heading, split_dt
from ..base import FusionInputs
from ..flags import (
    FLAG_ACC_REJECTED,
    FLAG_EULER_SINGULAR,
    FLAG_INNOVATION_REJECTED,
    FLAG_MAG_DISTURBED,
    FLAG_SINGULAR_ZONE,
)
from .kernels import _angle_kernel, _output_chunk_kernel, _row_norms, _stage1_kernel
from .params import NAME, PaperParams
from .pipeline import _pipeline
from .state import PaperState


def _mag_reference_ut(inputs: FusionInputs) -> float | None:
    if inputs.mag is None:
        return None
    if inputs.mag_field_ut:
        return float(inputs.mag_field_ut)
    # the median field norm (over at most ~100 000 evenly spaced samples: a robust reference)
    step = max(1, len(inputs.mag) // 100_000)
    mag = np.asarray(inputs.mag, dtype=float)
    # in blocks of a multiple of step rows (the same rows: 0, step, 2·step, ...), each block's pages
    # of a spilled mag out of the process once read (the stride touches every page: 24 B a sample)
    rows = step * max(1, (1 << 16) // step)
    parts = []
    for lo in range(0, len(mag), rows):
        parts.append(_row_norms(mag[lo : lo + rows], step))
        release_rows(mag, lo, lo + rows)
    norms = np.concatenate(parts) if parts else np.empty(0)
    norms = norms[np.isfinite(norms)]
    return float(np.median(norms)) if len(norms) else None


def with_mag_reference(inputs: FusionInputs) -> FusionInputs:
    """``inputs`` with the field-norm reference of the whole recording set (``mag_field_ut``): a run
    in blocks then gates every block as :func:`run_paper` gates the whole (``FilterSpec.block_inputs``).
    """
    return replace(inputs, mag_field_ut=_mag_reference_ut(inputs))


def _noise(params: PaperParams, heading: bool):
    ra = np.deg2rad([params.tilt_noise_deg, params.tilt_noise_deg, params.yaw_noise_deg]) ** 2
    rr = np.full(3, params.rate_noise_rad_s**2)
    init_sig = np.array(
        [
            np.deg2rad(params.initial_angle_sigma_deg),
            params.initial_rate_sigma_rad_s,
            params.initial_bias_sigma_rad_s,
        ]
    )
    return ra, rr, init_sig


def run_paper_online(
    inputs: FusionInputs, params: PaperParams, state: PaperState | None = None
) -> tuple[Orientation, PaperState]:
    """Fast path (numba) of the paper's method; returns the result and the state to continue with."""
    heading = has_heading(inputs, state)
    mag_ref = state.mag_ref if state is not None else _mag_reference_ut(inputs)
    st = state.copy() if state is not None else PaperState.new(heading, mag_ref)
    init = state is None
    dt = split_dt(inputs, st.last_time_ns)
    n = len(dt)
    use = bool(heading and inputs.mag is not None)
    mag = np.ascontiguousarray(inputs.mag, dtype=float) if use else np.zeros((1, 3))
    ra, rr, init_sig = _noise(params, heading)
    # outputs allocated by numpy (large arrays get transparent huge pages), filled by the kernel
    e = np.empty
    quat, eul, sig, bias = e((n, 4)), e((n, 3)), e((n, 3)), e((n, 3))
    cov = e((n, 3, 3))
    acc_f, acc_in, gyr_f, gyr_in = e((n, 3)), e((n, 3)), e((n, 3)), e((n, 3))
    acc_pv, gyr_pv = e(n), e(n)
    innov, rate, ebias = e((n, 3)), e((n, 3)), e((n, 3))
    f_acc, f_mag, f_sing, f_rej, f_eul = (e(n, dtype=bool) for _ in range(5))
    acc = np.ascontiguousarray(inputs.acc, dtype=float)
    gyr = np.ascontiguousarray(inputs.gyr, dtype=float)
    c1 = (
        STANDARD_GRAVITY,
        float(params.acc_rejection_mps2),
        float(mag_ref) if mag_ref else 0.0,
        float(params.mag_rejection_pct),
        params.acc_noise_mps2**2,
        params.acc_process_mps2_sqrt_s**2,
        params.gyr_noise_rad_s**2,
        params.gyr_process_rad_s_sqrt_s**2,
        st.acc_x,
        st.acc_p,
        st.gyr_x,
        st.gyr_p,
    )
    c3 = (
        ra,
        rr,
        params.rate_walk_rad_s_sqrt_s**2,
        params.bias_walk_rad_s_sqrt_s**2,
        float(np.cos(np.deg2rad(params.singular_pitch_deg))),
        float(np.cos(np.deg2rad(params.noise_scaling_pitch_deg))),
        float(params.gate_sigma),
        float(params.gate_recovery_s),
        init_sig,
        st.X,
        st.P,
        st.Kc,
        st.meta,
    )
    sing_rad = float(np.deg2rad(EULER_SINGULAR_PITCH_DEG))

    def stage1(a: int, b: int) -> None:  # the measured angles go to innov, overwritten by stage 3
        _stage1_kernel(
            acc[a:b],
            gyr[a:b],
            mag[a:b] if use else mag,
            use,
            dt[a:b],
            init and a == 0,
            *c1,
            acc_f[a:b],
            acc_in[a:b],
            acc_pv[a:b],
            gyr_f[a:b],
            gyr_in[a:b],
            gyr_pv[a:b],
            innov[a:b],
            f_acc[a:b],
            f_mag[a:b],
        )

    def stage3(a: int, b: int) -> None:  # angle states to eul, variances to sig (made outputs below)
        _angle_kernel(
            f_acc[a:b],
            f_mag[a:b],
            gyr_f[a:b],
            dt[a:b],
            *c3,
            innov[a:b],
            eul[a:b],
            sig[a:b],
            rate[a:b],
            ebias[a:b],
            f_sing[a:b],
            f_rej[a:b],
        )

    def out(a: int, b: int) -> None:
        _output_chunk_kernel(
            eul[a:b], sig[a:b], ebias[a:b], heading, sing_rad, quat[a:b], cov[a:b], bias[a:b], f_eul[a:b]
        )

    _pipeline(n, stage1, stage3, out)
    if n:
        st = replace(st, last_time_ns=int(inputs.time_ns[-1]))
    diagnostics = {
        "acc_filtered_mps2": acc_f,
        "acc_innovation_mps2": acc_in,
        "acc_error_var_mps2_2": acc_pv,
        "gyr_filtered_rad_s": gyr_f,
        "gyr_innovation_rad_s": gyr_in,
        "gyr_error_var_rad2_s2": gyr_pv,
        "angle_innovation_rad": innov,
        "euler_rate_rad_s": rate,
        "euler_bias_rad_s": ebias,
    }
    flags = {
        FLAG_ACC_REJECTED: f_acc,
        FLAG_MAG_DISTURBED: f_mag,
        FLAG_SINGULAR_ZONE: f_sing,
        FLAG_INNOVATION_REJECTED: f_rej,
        FLAG_EULER_SINGULAR: f_eul,
    }
    o = Orientation(
        filter=NAME,
        time_ns=np.asarray(inputs.time_ns),
        quat=quat,
        euler_deg=eul,
        sigma_deg=sig,
        cov_rad2=cov,
        gyro_bias_rad_s=bias,
        flags=flags,
        diagnostics=diagnostics,
        heading_available=heading,
        params=asdict(params),
    )
    return o, st


def run_paper(inputs: FusionInputs, params: PaperParams) -> Orientation:
    """The paper's method over a whole recording (fast path)."""
    return run_paper_online(inputs, params, None)[0]
