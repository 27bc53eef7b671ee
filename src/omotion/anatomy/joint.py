"""Joint angles from two segment orientations: Grood–Suntay / ISB, with 1σ, with or without heading.

Joint coordinate system (Grood & Suntay 1983; ISB, Wu et al. 2002), segment frames ``x`` anterior,
``y`` superior, ``z`` right (:mod:`omotion.anatomy`):

* ``e1 = z`` of the proximal segment (the flexion axis, fixed in the thigh / upper arm);
* ``e3 = y`` of the distal segment (its long axis);
* ``e2 = e3 × e1`` normalised, the floating axis (anterior when the joint is straight).

Angles from dot products (:func:`grood_suntay_reference`, the slow reference written from this
definition): flexion ``α = flexion_sign · atan2(e2·y_p, e2·x_p)`` (the distal segment's rotation
about ``e1``, sign per joint: knee −1, elbow +1, so flexion is positive); adduction
``β = side · asin(e1·e3)``; internal rotation ``γ = side · atan2(e2·z_d, e2·x_d)``, ``side`` +1 for a
right limb, −1 for a left one (the frames are right-handed on both sides, so ``z`` is lateral on the
right and medial on the left; the sign makes adduction(+) and internal rotation(+) clinical on both).
The fast path (:func:`grood_suntay`) is the same as a Cardan Z-X-Y decomposition of the relative
rotation ``R = R_pᵀ R_d``: ``β = asin R₂₁``, ``α = atan2(−R₀₁, R₁₁)``, ``γ = atan2(−R₂₀, R₂₂)``.

Heading without a magnetometer (``no_mag=True``): each sensor's 6-D orientation has its own,
drifting heading. A hinge has no relative heading freedom: its axis is one line, ``z`` of both
segments. :func:`hinge_heading_correction` turns the distal segment about the vertical by the angle
between the two ``z`` axes' horizontal projections, averaged over a centred window
(``heading_window_s``) weighted by the projections' lengths (a vertical axis says nothing about
heading), so the joint angle does not drift however long the session (Laidig et al. 2017; Seel et
al. 2014). The common heading of both segments is irrelevant to joint angles.

1σ: the angles' covariance is ``Σ J_k C_k J_kᵀ`` over four independent error sources, each a small
rotation: the two orientations' earth-frame errors (``Orientation.cov_rad2``, else the diagonal of
``sigma_deg``) and the two mountings' segment-frame errors (``SegmentCalibration.sigma_deg``), the
Jacobians ``J_k`` by central differences of the fast path. With ``no_mag`` the orientations'
heading variance is replaced by the heading correction's (the earth-z rows of both covariances are
dropped: a common heading error does not change the angles, the relative one is the correction's).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..config import reject_unknown_keys
from ..conventions import NS_PER_S, quat_from_rotvec, quat_mul, quat_rotate, wrap_angle
from ..errors import CalibrationError
from ..records import Orientation
from .segment import JOINTS, JointCalibration, SegmentCalibration

__all__ = [
    "ANGLE_NAMES",
    "JointAngleParams",
    "JointAngles",
    "grood_suntay",
    "grood_suntay_reference",
    "hinge_heading_correction",
    "joint_angles",
    "segment_orientation",
]

#: Column order of every joint-angle array.
ANGLE_NAMES = ("flexion", "adduction", "rotation")
_E = np.eye(3)


@dataclass(frozen=True)
class JointAngleParams:
    """Settings of :func:`joint_angles`.

    Attributes
    ----------
    heading_window_s : float
        Centred averaging window of the hinge heading correction, s (10: the relative heading of two
        6-D filters drifts by gyroscope bias, < 1°/s; the window averages soft-tissue noise).
    heading_samples_per_s : float
        Independent samples per second assumed in the correction's 1σ (1: soft tissue and gait make
        neighbouring samples' errors alike).
    sigma_step_rad : float
        Step of the central differences of the σ propagation, rad (1e-4).
    """

    heading_window_s: float = 10.0
    heading_samples_per_s: float = 1.0
    sigma_step_rad: float = 1e-4

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, int | float) or not np.isfinite(v) or v <= 0:
                raise CalibrationError(
                    f"JointAngleParams.{f.name}: invalid value", expected="a finite number > 0", found=repr(v)
                )

    @classmethod
    def from_dict(cls, d: dict[str, Any], *, where: str = "joint-angle parameters") -> JointAngleParams:
        reject_unknown_keys(
            d, (f.name for f in dataclasses.fields(cls)), where=where, error=CalibrationError, section="joint"
        )
        return cls(**d)


@dataclass(frozen=True)
class JointAngles:
    """A joint's angles over a session (the ``/joint/<name>/angles`` topic and ``joint_<name>.csv``).

    ``time_ns`` (N,) int64; ``angles_deg`` (N, 3) flexion(+), adduction(+), internal rotation(+),
    degrees (:data:`ANGLE_NAMES`); ``sigma_deg`` (N, 3) their 1σ or None when the orientations have
    none; ``heading_correction_deg`` (N,) the distal segment's turn about the vertical (``no_mag``) or
    None; ``segment_quat`` the two segment orientations (N, 4) wxyz segment → ENU, after the correction.
    """

    joint: str
    side: str
    time_ns: np.ndarray
    angles_deg: np.ndarray
    sigma_deg: np.ndarray | None
    no_mag: bool
    heading_correction_deg: np.ndarray | None = None
    segment_quat: dict[str, np.ndarray] = field(default_factory=dict)
    params: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.time_ns)

    @property
    def flexion_deg(self) -> np.ndarray:
        return self.angles_deg[:, 0]


# --------------------------------------------------------------------------------------------------
# the angles
# --------------------------------------------------------------------------------------------------


def _side_sign(side: str) -> float:
    if side not in ("right", "left"):
        raise CalibrationError("invalid side", expected="right or left", found=repr(side))
    return 1.0 if side == "right" else -1.0


def _matrices(q: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices of wxyz quaternions (columns: the rotated basis)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=-2,
    )


def grood_suntay(
    q_proximal: np.ndarray, q_distal: np.ndarray, *, side: str = "right", flexion_sign: float = -1.0
) -> np.ndarray:
    """Flexion, adduction, internal rotation (N, 3) rad of two segment orientations (fast path).

    ``q_proximal``, ``q_distal``: (N, 4) or (4,) wxyz segment → ENU (segment frames of
    :mod:`omotion.anatomy`). ``flexion_sign``: −1 for the knee, +1 for the elbow
    (:data:`~omotion.anatomy.segment.JOINTS`).
    """
    s = _side_sign(side)
    rp = _matrices(np.atleast_2d(q_proximal))
    rd = _matrices(np.atleast_2d(q_distal))
    r = np.einsum("nji,njk->nik", rp, rd)  # R_pᵀ R_d
    beta = np.arcsin(np.clip(r[:, 2, 1], -1.0, 1.0))
    alpha = np.arctan2(-r[:, 0, 1], r[:, 1, 1])
    gamma = np.arctan2(-r[:, 2, 0], r[:, 2, 2])
    return np.stack([flexion_sign * alpha, s * beta, s * gamma], axis=1)


def grood_suntay_reference(
    q_proximal: np.ndarray, q_distal: np.ndarray, *, side: str = "right", flexion_sign: float = -1.0
) -> np.ndarray:
    """The slow reference of :func:`grood_suntay`, one sample at a time from the definition.

    Builds the segment axes in the earth frame (each quaternion rotating the unit vectors), the
    joint axes ``e1 = z_p``, ``e3 = y_d``, ``e2 = e3 × e1 / ‖e3 × e1‖`` and the angles from dot
    products (module docstring). Radians, (N, 3).
    """
    s = _side_sign(side)
    qp = np.atleast_2d(np.asarray(q_proximal, dtype=float))
    qd = np.atleast_2d(np.asarray(q_distal, dtype=float))
    out = np.empty((len(qp), 3))
    for i in range(len(qp)):
        xp, yp, zp = (quat_rotate(qp[i], e) for e in _E)
        xd, yd, zd = (quat_rotate(qd[i], e) for e in _E)
        e1, e3 = zp, yd
        e2 = np.cross(e3, e1)
        e2 = e2 / np.linalg.norm(e2)
        alpha = np.arctan2(float(e2 @ yp), float(e2 @ xp))
        beta = np.arcsin(np.clip(float(e1 @ e3), -1.0, 1.0))
        gamma = np.arctan2(float(e2 @ zd), float(e2 @ xd))
        out[i] = (flexion_sign * alpha, s * beta, s * gamma)
    return out


# --------------------------------------------------------------------------------------------------
# segments and heading
# --------------------------------------------------------------------------------------------------


def segment_orientation(q_sensor: np.ndarray, calibration: SegmentCalibration) -> np.ndarray:
    """Segment → ENU (N, 4) wxyz from the sensor's orientation (N, 4) and its mounting."""
    return quat_mul(np.asarray(q_sensor, dtype=float), calibration.segment_to_sensor)


def _centred_sum(x: np.ndarray, t_s: np.ndarray, half_s: float) -> np.ndarray:
    c = np.concatenate([np.zeros((1,) + x.shape[1:], dtype=x.dtype), np.cumsum(x, axis=0)])
    lo = np.searchsorted(t_s, t_s - half_s, side="left")
    hi = np.searchsorted(t_s, t_s + half_s, side="right")
    return c[hi] - c[lo]


def hinge_heading_correction(
    q_proximal: np.ndarray,
    q_distal: np.ndarray,
    time_ns: np.ndarray,
    params: JointAngleParams | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The distal segment's turn about the vertical that makes the two hinge axes coincide.

    ``q_proximal``, ``q_distal``: (N, 4) wxyz segment → ENU with independent headings (6-D). Returns
    ``delta`` (N,) rad, to apply as ``R_z(delta) ⊗ q_distal``, and its 1σ (N,) rad.
    """
    p = params or JointAngleParams()
    t = (np.asarray(time_ns) - time_ns[0]) / NS_PER_S
    z1 = quat_rotate(q_proximal, _E[2])
    z2 = quat_rotate(q_distal, _E[2])
    h1 = z1[:, 0] + 1j * z1[:, 1]
    h2 = z2[:, 0] + 1j * z2[:, 1]
    # h1·conj(h2) has the angle from z2's projection to z1's and the weight |h1||h2|
    c = h1 * np.conj(h2)
    s = _centred_sum(c, t, 0.5 * p.heading_window_s)
    delta = np.angle(s)
    w = np.abs(c)
    wsum = _centred_sum(w, t, 0.5 * p.heading_window_s)
    dev = wrap_angle(np.angle(c) - delta)
    var = _centred_sum(w * dev**2, t, 0.5 * p.heading_window_s) / np.maximum(wsum, 1e-12)
    n_ind = max(p.heading_window_s * p.heading_samples_per_s, 1.0)
    sigma = np.sqrt(var / n_ind)
    sigma = np.where(wsum > 1e-6, sigma, np.pi)
    return delta, sigma


# --------------------------------------------------------------------------------------------------
# the whole computation
# --------------------------------------------------------------------------------------------------


def _orientation_cov(o: Orientation) -> np.ndarray | None:
    if o.cov_rad2 is not None:
        return np.asarray(o.cov_rad2, dtype=float)
    if o.sigma_deg is not None:
        s = np.deg2rad(np.nan_to_num(np.asarray(o.sigma_deg, dtype=float), nan=0.0))
        cov = np.zeros((len(s), 3, 3))
        cov[:, [0, 1, 2], [0, 1, 2]] = s**2
        return cov
    return None


def _propagate(
    qp: np.ndarray,
    qd: np.ndarray,
    covs_earth: tuple[np.ndarray, np.ndarray],
    covs_mount: tuple[np.ndarray, np.ndarray],
    angles: np.ndarray,
    fn,
    h: float,
) -> np.ndarray:
    """(N, 3) 1σ rad of the angles: central differences over earth (left) and segment (right) errors."""
    n = len(qp)
    var = np.zeros((n, 3, 3))
    for which in (0, 1):
        for frame in ("earth", "segment"):
            jac = np.zeros((n, 3, 3))
            for k in range(3):
                dq = quat_from_rotvec(h * _E[k])
                dqm = quat_from_rotvec(-h * _E[k])
                pair = []
                for d in (dq, dqm):
                    a, b = qp, qd
                    if which == 0:
                        a = quat_mul(d, qp) if frame == "earth" else quat_mul(qp, d)
                    else:
                        b = quat_mul(d, qd) if frame == "earth" else quat_mul(qd, d)
                    pair.append(fn(a, b))
                jac[:, :, k] = wrap_angle(pair[0] - pair[1]) / (2 * h)
            c = covs_earth[which] if frame == "earth" else covs_mount[which]
            if c.ndim == 2:
                c = np.broadcast_to(c, (n, 3, 3))
            var += np.einsum("nij,njk,nlk->nil", jac, c, jac)
    return np.sqrt(np.clip(np.diagonal(var, axis1=1, axis2=2), 0.0, None))


def joint_angles(
    proximal: Orientation,
    distal: Orientation,
    calibration: JointCalibration,
    *,
    no_mag: bool = False,
    params: JointAngleParams | None = None,
) -> JointAngles:
    """A hinge joint's Grood–Suntay angles over a session, with their 1σ.

    Parameters
    ----------
    proximal, distal : Orientation
        The two sensors' orientations (sensor → ENU) on one time base (same ``time_ns``), e.g. from
        :func:`omotion.fusion.fuse`; with ``no_mag`` their headings may be independent (6-D).
    calibration : JointCalibration
        From :func:`omotion.anatomy.calibrate_joint` (a failed verdict is refused).
    no_mag : bool
        Relative heading from the hinge constraint (:func:`hinge_heading_correction`) instead of the
        orientations' own headings.
    params : JointAngleParams, optional

    Raises
    ------
    CalibrationError
        Orientations on different time bases, or a calibration whose verdict is ``fail``.
    """
    p = params or JointAngleParams()
    spec = JOINTS[calibration.joint]
    if calibration.gate.verdict == "fail":
        raise CalibrationError(
            "the joint calibration failed its quality gate",
            where=f"{calibration.joint} angles",
            expected="a calibration with verdict pass or warn",
            found="fail: " + "; ".join(calibration.gate.reasons),
        )
    if len(proximal) != len(distal) or not np.array_equal(proximal.time_ns, distal.time_ns):
        raise CalibrationError(
            "the two orientations are not on one time base",
            where=f"{calibration.joint} angles",
            expected="the same time_ns (align the sensors' clocks first)",
            found=f"{len(proximal)} and {len(distal)} samples",
        )
    qp = segment_orientation(proximal.quat, calibration.proximal)
    qd = segment_orientation(distal.quat, calibration.distal)
    heading = None
    hsig = None
    if no_mag:
        delta, hsig = hinge_heading_correction(qp, qd, proximal.time_ns, p)
        qd = quat_mul(quat_from_rotvec(delta[:, None] * _E[2]), qd)
        heading = np.rad2deg(delta)

    def fn(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return grood_suntay(a, b, side=calibration.side, flexion_sign=spec.flexion_sign)

    ang = fn(qp, qd)
    sigma = None
    cp, cd = _orientation_cov(proximal), _orientation_cov(distal)
    if cp is not None and cd is not None:
        if no_mag:
            cp = cp.copy()
            cd = cd.copy()
            for c in (cp, cd):
                c[:, 2, :] = 0.0
                c[:, :, 2] = 0.0
            cd[:, 2, 2] = hsig**2
        mp = np.diag(np.deg2rad(calibration.proximal.sigma_deg) ** 2)
        md = np.diag(np.deg2rad(calibration.distal.sigma_deg) ** 2)
        sigma = np.rad2deg(_propagate(qp, qd, (cp, cd), (mp, md), ang, fn, p.sigma_step_rad))
    return JointAngles(
        joint=calibration.joint,
        side=calibration.side,
        time_ns=np.asarray(proximal.time_ns),
        angles_deg=np.rad2deg(ang),
        sigma_deg=sigma,
        no_mag=bool(no_mag),
        heading_correction_deg=heading,
        segment_quat={spec.proximal: qp, spec.distal: qd},
        params=dataclasses.asdict(p),
    )
