"""A two-segment leg (thigh and shank, hinge knee) with one simulated sensor on each segment.

:func:`simulate_chain` returns one :class:`~omotion.records.Recording` per sensor (``"thigh"``,
``"shank"``), on one clock, measured through the product simulator's error model
(:func:`omotion.simulation.session.measure`, :class:`~omotion.simulation.sensor.SensorModel`), and
the truth: each segment's orientation, each sensor's mounting (rotation and position on its segment)
and the knee angles.

Segment frames (ISB, Wu et al. 2002; right-handed for both legs): ``x`` anterior, ``y`` superior
(along the long axis, towards the proximal joint), ``z`` to the subject's right. Standing upright
every segment frame is ``B(ψ) = R_z,earth(ψ) ⊗ R_x(90°)`` (``y`` up, ``x`` facing heading ψ). The
kinematic chain::

    Q_thigh = B(ψ(t)) ⊗ R_z(hip_flexion) ⊗ R_x(hip_adduction) ⊗ R_y(hip_rotation)
    Q_shank = Q_thigh ⊗ R_z(−knee_flexion) ⊗ R_x(s·knee_adduction) ⊗ R_y(s·knee_rotation)

with ``s = +1`` for a right leg and ``−1`` for a left one (so that adduction(+) and internal
rotation(+) mean the same clinically on both sides, :mod:`omotion.anatomy.joint`). The knee is a
hinge (adduction = rotation = 0) unless ``knee_coupling`` adds a small screw-home rotation and
varus motion. Each sensor::

    q_sensor = Q_segment ⊗ exp(soft_tissue(t)) ⊗ m*        (m: segment → sensor, the mounting)

``m`` is drawn per seed: every Euler angle uniform in ±``mount_max_deg`` (30° by default) off the
segment axes; the position on the segment (lateral thigh, anterior shank) is drawn too and gives the
lever-arm accelerations. ``soft_tissue(t)``, the sensor's rotation against the bone: the skin
sliding as the muscles work, ``soft_tissue_deg`` about a random axis per 90° of the segment's drive
(hip flexion for the thigh, knee flexion for the shank; Dumas et al. and Cereatti et al. report such
angle-coupled artifacts of a few degrees), plus a wobble of three 8–15 Hz sinusoids per axis, rms
``WOBBLE_FRACTION · soft_tissue_deg``, only while the leg moves (not in the still poses).

Protocol (times drawn per seed): a calibration pose standing still (``still_s``, ≥ 3 s), then
``n_swings`` (≥ 5) knee lifts (hip flexion 25–45°, knee flexion 70–95°, small hip ab/adduction and
rotation and a turn of the body, which the joint-axis fit needs), a short rest, then blocks of
walking (1.2 m/s, 0.85–1 strides/s, 180° turns every 8–12 s) and of sitting (sit down, 3–4 seated
knee extensions, stand up) until ``duration_s``; with ``end_swings`` a closing calibration (pose,
knee lifts, pose to the end) takes the session's last seconds (the clocks' drift is measured on it).

The recordings' ``truth.quat`` are the sensors' true orientations; the rest of the truth is in the
returned :class:`ChainSession`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..conventions import DEG, NS_PER_S, quat_conj, quat_from_rotvec, quat_mul, quat_rotate
from ..errors import ConfigError
from ..records import Recording, SessionInfo, Truth
from .motions import Trajectory, envelope_rate, smoothstep, smoothstep_rate
from .sensor import MagDisturbance, SensorModel
from .session import _DEVICE, MEASURE_RNG_NAMES, _start_time_ns, device_clock_ns, measure_trajectory

__all__ = ["SEGMENTS", "ChainPhase", "ChainSession", "simulate_chain"]

#: The chain's segments, proximal first.
SEGMENTS = ("thigh", "shank")
_X, _Y, _Z = np.eye(3)
#: Rms of the soft-tissue wobble as a fraction of ``soft_tissue_deg``.
WOBBLE_FRACTION = 0.2
#: Thigh length (hip to knee), m.
THIGH_LENGTH_M = 0.42
#: Body frame of a segment standing upright facing east: y up, x east, z south (right).
_UPRIGHT = quat_from_rotvec(np.array([np.pi / 2, 0.0, 0.0]))


@dataclass(frozen=True)
class ChainPhase:
    """One phase of the protocol: ``name`` (``still``, ``swings``, ``rest``, ``walk``, ``sit``,
    ``seated-extensions``, ``stand``), ``start_s`` and ``stop_s`` from the first sample.
    """

    name: str
    start_s: float
    stop_s: float


@dataclass(frozen=True)
class ChainSession:
    """A simulated two-segment session and its truth.

    Attributes
    ----------
    recordings : dict[str, Recording]
        ``"thigh"`` and ``"shank"``: what each sensor recorded (same clock; with a lossy
        ``SensorModel`` each keeps its own samples, see ``keep``).
    time_ns : (N,) int64
        The full sample grid (UTC epoch ns) the truth arrays below are on.
    keep : dict[str, (N,) bool]
        Samples of the grid each recording kept.
    segment_quat : dict[str, (N, 4)]
        True segment orientation, wxyz, segment → ENU.
    mounting_quat : dict[str, (4,)]
        True mounting, wxyz, segment → sensor (``q_sensor = Q_segment ⊗ m*`` without soft tissue).
    mounting_position_m : dict[str, (3,)]
        Sensor position on its segment, segment frame, m (thigh: from the hip; shank: from the knee).
    joint_angles_deg : (N, 3)
        True knee flexion(+), adduction(+), internal rotation(+), degrees.
    hip_angles_deg : (N, 3)
        Hip flexion, adduction, rotation as driven (degrees, ZXY of the thigh against the upright body).
    side : str
        ``"right"`` or ``"left"``.
    phases : tuple of ChainPhase
        The protocol, in time order.
    params : dict
        Everything drawn (JSON-able): amplitudes, mountings, soft tissue, device seeds.
    """

    recordings: dict[str, Recording]
    time_ns: np.ndarray
    keep: dict[str, np.ndarray]
    segment_quat: dict[str, np.ndarray]
    mounting_quat: dict[str, np.ndarray]
    mounting_position_m: dict[str, np.ndarray]
    joint_angles_deg: np.ndarray
    hip_angles_deg: np.ndarray
    side: str
    phases: tuple[ChainPhase, ...]
    params: dict[str, Any]

    @property
    def t_s(self) -> np.ndarray:
        """(N,) s from the first sample."""
        return (self.time_ns - self.time_ns[0]) / NS_PER_S

    def phase(self, name: str) -> ChainPhase:
        """The first phase called ``name`` (KeyError if none)."""
        for p in self.phases:
            if p.name == name:
                return p
        raise KeyError(name)

    def mask(self, *names: str) -> np.ndarray:
        """(N,) bool: grid samples inside any phase of those names."""
        t = self.t_s
        out = np.zeros(len(t), dtype=bool)
        for p in self.phases:
            if p.name in names:
                out |= (t >= p.start_s) & (t < p.stop_s)
        return out


# --------------------------------------------------------------------------------------------------
# smooth kernels (C² in t)
# --------------------------------------------------------------------------------------------------


def _bump(t: np.ndarray, t0: float, dur: float) -> np.ndarray:
    """64 s³(1−s)³ on s = (t − t0)/dur ∈ [0, 1] (peak 1 at the middle, zero 1st and 2nd derivative
    at both ends), 0 outside; ``t`` sorted (computed on the window only).
    """
    out = np.zeros_like(t, dtype=float)
    lo, hi = np.searchsorted(t, [t0, t0 + dur])
    s = (t[lo:hi] - t0) / dur
    out[lo:hi] = 64.0 * s**3 * (1.0 - s) ** 3
    return out


def _step(t: np.ndarray, t0: float, dur: float) -> np.ndarray:
    """``smoothstep((t − t0)/dur)`` for sorted ``t``, computed on the window only."""
    lo, hi = np.searchsorted(t, [t0, t0 + dur])
    out = np.zeros_like(t, dtype=float)
    out[hi:] = 1.0
    out[lo:hi] = smoothstep((t[lo:hi] - t0) / dur)
    return out


def _envelope(t: np.ndarray, start_s: float, stop_s: float, ramp_s: float) -> np.ndarray:
    """:func:`~omotion.simulation.motions.envelope` for sorted ``t``."""
    return _step(t, start_s, ramp_s) * (1.0 - _step(t, stop_s - ramp_s, ramp_s))


def _phase_bump(phi: np.ndarray, start: float, width: float) -> np.ndarray:
    """The bump of :func:`_bump` over a gait phase (any order)."""
    s = np.clip((phi - start) / width, 0.0, 1.0)
    return 64.0 * s**3 * (1.0 - s) ** 3


def _axis_quat(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    return quat_from_rotvec(np.asarray(angle, dtype=float)[:, None] * axis)


# --------------------------------------------------------------------------------------------------
# the protocol
# --------------------------------------------------------------------------------------------------


def _cached(owner: Any, name: str, t: np.ndarray, fn: Any) -> Any:
    """``fn(t)``, remembered for the last few time grids (both sensors evaluate the same grids:
    ``t`` and the finite-difference offsets ``t ± h``).
    """
    cache = owner.__dict__.setdefault(name, {})
    key = (len(t), t.tobytes()[:64], t.tobytes()[-64:], float(np.sum(t)))
    if key not in cache:
        if len(cache) >= 8:
            cache.pop(next(iter(cache)))
        cache[key] = fn(t)
    return cache[key]


class _Protocol:
    """Joint angles, body heading and pelvis motion versus time for one drawn protocol."""

    def __init__(
        self,
        duration_s: float,
        still_s: float,
        n_swings: int,
        rng: np.random.Generator,
        end_swings: int = 0,
    ) -> None:
        self.heading0 = float(rng.uniform(0.0, 2 * np.pi))
        self.phases: list[ChainPhase] = [ChainPhase("still", 0.0, still_s)]
        self.swings: list[dict[str, float]] = []
        t = self._draw_swings(still_s + 0.5, n_swings, rng)
        self.phases.append(ChainPhase("swings", still_s + 0.5, t))
        self.phases.append(ChainPhase("rest", t, t + 1.5))
        t += 1.5
        self.walks: list[dict[str, Any]] = []
        self.sits: list[dict[str, Any]] = []
        # the closing calibration (``end_swings``): a pose, the swings, a pose to the end; the walking and
        # sitting blocks stop where it starts (each drawn whole, dropped when it would not fit)
        end_block = (2 * still_s + 3.3 * end_swings + 1.0) if end_swings else 0.0
        t_stop = duration_s - end_block
        while t < t_stop:
            state = (len(self.phases), len(self.walks), len(self.sits))
            t_next = self._draw_block(t, rng)
            if end_swings and t_next > t_stop:
                del self.phases[state[0] :], self.walks[state[1] :], self.sits[state[2] :]
                break
            t = t_next
        if end_swings:
            t0 = max(t, t_stop)
            self.phases.append(ChainPhase("end-still", t0, t0 + still_s))
            t1 = self._draw_swings(t0 + still_s + 0.5, end_swings, rng)
            self.phases.append(ChainPhase("end-swings", t0 + still_s + 0.5, t1))
            self.phases.append(ChainPhase("end-pose", t1, duration_s))
        self.duration_s = duration_s

    def _draw_swings(self, t: float, n: int, rng: np.random.Generator) -> float:
        """``n`` knee lifts from ``t``, appended to ``self.swings``; the time after them."""
        for _ in range(n):
            dur = float(rng.uniform(2.4, 3.2))
            self.swings.append(
                {
                    "start_s": t,
                    "duration_s": dur,
                    "knee_deg": float(rng.uniform(70.0, 95.0)),
                    "hip_deg": float(rng.uniform(25.0, 45.0)),
                    "hip_adduction_deg": float(rng.uniform(-8.0, 8.0)),
                    "hip_rotation_deg": float(rng.uniform(-8.0, 8.0)),
                    "turn_deg": float(rng.uniform(10.0, 20.0) * rng.choice([-1.0, 1.0])),
                }
            )
            t += dur + 0.3
        return t

    def _draw_block(self, t: float, rng: np.random.Generator) -> float:
        """One walking and sitting block from ``t``; the time after it."""
        walk_s = float(rng.uniform(30.0, 45.0))
        turns = []
        tt = t + float(rng.uniform(8.0, 12.0))
        while tt < t + walk_s - 4.0:
            turns.append(tt)
            tt += float(rng.uniform(8.0, 12.0))
        self.walks.append(
            {
                "start_s": t,
                "stop_s": t + walk_s,
                "stride_hz": float(rng.uniform(0.85, 1.0)),
                "speed_mps": 1.2,
                "turns_s": turns,
                "turn_sign": float(rng.choice([-1.0, 1.0])),
            }
        )
        self.phases.append(ChainPhase("walk", t, t + walk_s))
        t += walk_s + 2.0
        n_ext = int(rng.integers(3, 5))
        sit = {"down_s": t, "extensions": []}
        self.phases.append(ChainPhase("sit", t, t + 3.0))
        t += 3.0 + 1.0
        ext_start = t
        for _ in range(n_ext):
            sit["extensions"].append(
                {"start_s": t, "duration_s": 3.0, "knee_min_deg": float(rng.uniform(5.0, 20.0))}
            )
            t += 3.0 + 2.0
        self.phases.append(ChainPhase("seated-extensions", ext_start, t))
        sit["up_s"] = t
        self.phases.append(ChainPhase("stand", t, t + 3.0))
        t += 3.0 + 2.0
        self.sits.append(sit)
        return t

    def params(self) -> dict[str, Any]:
        return {
            "heading0_deg": float(np.rad2deg(self.heading0)),
            "swings": self.swings,
            "walks": self.walks,
            "sits": self.sits,
        }

    def activity(self, t: np.ndarray) -> np.ndarray:
        """0 in the still poses, 1 while moving (smooth): scales the soft-tissue motion."""
        return _cached(self, "_activity_cache", t, self._activity)

    def _activity(self, t: np.ndarray) -> np.ndarray:
        a = np.zeros_like(t)
        for sw in self.phases:
            if sw.name in ("swings", "end-swings"):
                a = np.maximum(a, _envelope(t, sw.start_s - 0.3, sw.stop_s + 0.3, 0.3))
        for w in self.walks:
            a = np.maximum(a, _envelope(t, w["start_s"], w["stop_s"], 1.0))
        for s in self.sits:
            a = np.maximum(a, _envelope(t, s["down_s"], s["up_s"] + 3.0, 0.5))
        return a

    def heading(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Body heading ψ (rad, about up) and its rate (rad/s)."""
        return _cached(self, "_heading_cache", t, self._heading)

    def _heading(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        psi = np.full_like(t, self.heading0)
        rate = np.zeros_like(t)
        for s in self.swings:
            a = s["turn_deg"] * DEG
            psi += a * _bump(t, s["start_s"], s["duration_s"])
        for w in self.walks:
            for k, tt in enumerate(w["turns_s"]):
                sign = w["turn_sign"] * (1.0 if k % 2 == 0 else -1.0)
                psi += sign * np.pi * _step(t, tt, 2.5)
                rate += sign * np.pi * smoothstep_rate((t - tt) / 2.5) / 2.5
        # the swing turns' rate: derivative of the bump, by the same formula's difference quotient
        h = 1e-5
        for s in self.swings:
            a = s["turn_deg"] * DEG
            rate += (
                a
                * (_bump(t + h, s["start_s"], s["duration_s"]) - _bump(t - h, s["start_s"], s["duration_s"]))
                / (2 * h)
            )
        return psi, rate

    def angles(self, t: np.ndarray) -> dict[str, np.ndarray]:
        """Hip flexion/adduction/rotation, knee flexion (rad) and the seated fraction."""
        return _cached(self, "_angles_cache", t, self._angles)

    def _angles(self, t: np.ndarray) -> dict[str, np.ndarray]:
        hf = np.zeros_like(t)
        ha = np.zeros_like(t)
        hr = np.zeros_like(t)
        kf = np.zeros_like(t)
        for s in self.swings:
            b = _bump(t, s["start_s"], s["duration_s"])
            kf += s["knee_deg"] * DEG * b
            hf += s["hip_deg"] * DEG * b
            ha += s["hip_adduction_deg"] * DEG * b
            hr += s["hip_rotation_deg"] * DEG * b
        for w in self.walks:
            lo, hi = np.searchsorted(t, [w["start_s"], w["stop_s"]])
            tw = t[lo:hi]
            env = _envelope(tw, w["start_s"], w["stop_s"], 1.5)
            phi = np.mod(w["stride_hz"] * (tw - w["start_s"]), 1.0)
            knee = 15.0 * _phase_bump(phi, 0.0, 0.3) + 60.0 * _phase_bump(phi, 0.5, 0.5)
            kf[lo:hi] += env * knee * DEG
            hf[lo:hi] += env * (10.0 + 20.0 * np.cos(2 * np.pi * phi)) * DEG
            ha[lo:hi] += env * 5.0 * np.sin(2 * np.pi * phi) * DEG
            hr[lo:hi] += env * 4.0 * np.sin(2 * np.pi * phi + 1.0) * DEG
        seated = np.zeros_like(t)
        for s in self.sits:
            seated += _step(t, s["down_s"], 3.0) - _step(t, s["up_s"], 3.0)
            for e in s["extensions"]:
                kf -= (90.0 - e["knee_min_deg"]) * DEG * _bump(t, e["start_s"], e["duration_s"])
        hf += 90.0 * DEG * seated
        kf += 90.0 * DEG * seated
        return {"hf": hf, "ha": ha, "hr": hr, "kf": kf, "seated": seated}

    def pelvis_offset(self, t: np.ndarray) -> np.ndarray:
        """Pelvis vertical motion (m, ENU): gait bounce and the drop when sitting."""
        z = np.zeros_like(t)
        for w in self.walks:
            env = _envelope(t, w["start_s"], w["stop_s"], 1.5)
            z += 0.02 * env * np.cos(4 * np.pi * w["stride_hz"] * (t - w["start_s"]))
        for s in self.sits:
            z -= 0.45 * (_step(t, s["down_s"], 3.0) - _step(t, s["up_s"], 3.0))
        out = np.zeros((len(t), 3))
        out[:, 2] = z
        return out

    def pelvis_horizontal_acc(self, t: np.ndarray) -> np.ndarray:
        """Pelvis horizontal acceleration (m/s², ENU) of walking at ``v·env(t)`` along the heading."""
        psi, rate = self.heading(t)
        acc = np.zeros((len(t), 3))
        d = np.stack([np.cos(psi), np.sin(psi), np.zeros_like(psi)], axis=1)
        dperp = np.stack([-np.sin(psi), np.cos(psi), np.zeros_like(psi)], axis=1)
        for w in self.walks:
            env = _envelope(t, w["start_s"], w["stop_s"], 1.5)
            env_rate = envelope_rate(t, w["start_s"], w["stop_s"], 1.5)
            v = w["speed_mps"]
            acc += v * (env_rate[:, None] * d + (env * rate)[:, None] * dperp)
        return acc


class _Chain:
    """Segment orientations of the drawn protocol."""

    def __init__(self, protocol: _Protocol, side_sign: float, coupling: float) -> None:
        self.p = protocol
        self.s = side_sign
        self.coupling = coupling

    def knee_truth(self, t: np.ndarray) -> np.ndarray:
        """(N, 3) rad: flexion, adduction, internal rotation."""
        kf = self.p.angles(t)["kf"]
        ka = self.coupling * 0.05 * kf
        kr = -self.coupling * 0.1 * kf  # screw-home: external rotation as the knee extends
        return np.stack([kf, ka, kr], axis=1)

    def segments(self, t: np.ndarray) -> dict[str, np.ndarray]:
        """Segment → ENU (N, 4) of the thigh and the shank at ``t``."""
        return _cached(self, "_segments_cache", t, self._segments)

    def _segments(self, t: np.ndarray) -> dict[str, np.ndarray]:
        a = self.p.angles(t)
        psi, _ = self.p.heading(t)
        body = quat_mul(_axis_quat(_Z, psi), _UPRIGHT)
        thigh = quat_mul(
            body,
            quat_mul(_axis_quat(_Z, a["hf"]), quat_mul(_axis_quat(_X, a["ha"]), _axis_quat(_Y, a["hr"]))),
        )
        k = self.knee_truth(t)
        knee = quat_mul(
            _axis_quat(_Z, -k[:, 0]),
            quat_mul(_axis_quat(_X, self.s * k[:, 1]), _axis_quat(_Y, self.s * k[:, 2])),
        )
        return {"thigh": thigh, "shank": quat_mul(thigh, knee)}


class _SensorTrajectory(Trajectory):
    """One sensor on the chain: orientation with soft tissue, position from the hip, pelvis motion."""

    def __init__(
        self,
        chain: _Chain,
        segment: str,
        mount: np.ndarray,
        position_m: np.ndarray,
        tissue: dict[str, np.ndarray],
        duration_s: float,
    ) -> None:
        super().__init__(duration_s)
        self.chain = chain
        self.segment = segment
        self.mount_conj = quat_conj(mount)
        self.position_m = position_m
        self.tissue = tissue

    def soft_tissue(self, t: np.ndarray) -> np.ndarray:
        f, ph, amp = self.tissue["freq_hz"], self.tissue["phase_rad"], self.tissue["amplitude_rad"]
        # (N, 3, K) sinusoids summed over K: the wobble of the soft tissue while moving
        rv = (amp * np.sin(2 * np.pi * f * t[:, None, None] + ph)).sum(axis=2)
        rv = rv * self.chain.p.activity(t)[:, None]
        # the skin sliding over the bone as the muscles work: proportional to the segment's angle
        a = self.chain.p.angles(t)
        drive = a["hf"] if self.segment == "thigh" else a["kf"]
        return rv + (drive / (np.pi / 2))[:, None] * self.tissue["coupled_rad"]

    def quat(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        seg = self.chain.segments(t)[self.segment]
        return quat_mul(quat_mul(seg, quat_from_rotvec(self.soft_tissue(t))), self.mount_conj)

    def position(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        segs = self.chain.segments(t)
        p = self.chain.p.pelvis_offset(t)
        if self.segment == "thigh":
            return p + quat_rotate(segs["thigh"], self.position_m)
        knee = quat_rotate(segs["thigh"], -THIGH_LENGTH_M * _Y)
        return p + knee + quat_rotate(segs["shank"], self.position_m)

    def linear_acc(self, t: np.ndarray) -> np.ndarray:
        return super().linear_acc(t) + self.chain.p.pelvis_horizontal_acc(np.asarray(t, dtype=float))


def _zxy_deg(q_rel: np.ndarray) -> np.ndarray:
    """Intrinsic Z-X-Y angles (deg) of relative rotations (hip angles of the truth record)."""
    from scipy.spatial.transform import Rotation

    from ..conventions import wxyz_to_xyzw

    return Rotation.from_quat(wxyz_to_xyzw(q_rel)).as_euler("ZXY", degrees=True)


def simulate_chain(
    *,
    duration_s: float = 120.0,
    sample_rate_hz: float = 100.0,
    seed: int = 0,
    sensor: SensorModel | None = None,
    side: str = "right",
    still_s: float = 4.0,
    n_swings: int = 6,
    mount_max_deg: float = 30.0,
    soft_tissue_deg: float = 1.0,
    knee_coupling: float = 0.0,
    device_seeds: Mapping[str, int] | None = None,
    field_ut: float = 48.0,
    dip_deg: float = 60.0,
    disturbances: Sequence[MagDisturbance] | None = None,
    subject: str = "SIM01",
    start_time: str = "2026-03-14T10:22:05+03:00",
    end_swings: int = 0,
) -> ChainSession:
    """Simulate a thigh and a shank sensor on a hinge-knee leg (see the module docstring).

    Parameters
    ----------
    duration_s : float
        Session length, s (≥ the calibration: ``still_s`` + ~3 s per swing + 2 s).
    sample_rate_hz : float
        Rate of both sensors, Hz (same clock).
    seed : int
        Seed of the protocol, the mountings, the soft tissue and the sensors' session noise.
    sensor : SensorModel, optional
        Both sensors' error model (default :meth:`SensorModel.typical`).
    side : "right" or "left"
    still_s : float
        The standing calibration pose at the start, s (≥ 3).
    n_swings : int
        Knee-lift swings after the pose (≥ 1; the calibration wants ≥ 5).
    mount_max_deg : float
        Each Euler angle (ZYX) of the mounting drawn uniform in ±this, degrees.
    soft_tissue_deg : float
        Soft-tissue rotation per 90° of the segment's drive, degrees (module docstring).
    knee_coupling : float
        0: pure hinge. 1: adduction 0.05·flexion and external rotation 0.1·flexion (screw-home).
    device_seeds : mapping, optional
        ``{"thigh": d1, "shank": d2}``: each device's own errors as :func:`~omotion.simulation.simulate`
        draws them for that ``device_seed`` (a ``figure8`` simulated with the same device seed and
        sensor model calibrates the same magnetometer). Default ``1000 + 2·seed`` and ``1001 + 2·seed``.
    field_ut, dip_deg, disturbances
        Magnetic field and disturbance episodes, as in :func:`~omotion.simulation.simulate`.
    end_swings : int
        A closing calibration of this many knee lifts between two still poses (``end-still``,
        ``end-swings``, ``end-pose`` to the last sample); 0 (default): none, the session as before.

    Returns
    -------
    ChainSession

    Raises
    ------
    ConfigError
        An invalid side, duration, rate, pose length or mounting range.
    """
    if side not in ("right", "left"):
        raise ConfigError(
            "invalid side", where="simulate_chain", expected="'right' or 'left'", found=repr(side)
        )
    if not (0 < sample_rate_hz <= 10_000):
        raise ConfigError(
            "invalid sample rate", expected="0 < sample_rate_hz ≤ 10000", found=repr(sample_rate_hz)
        )
    if not still_s >= 0.5 or not isinstance(n_swings, int) or n_swings < 0:
        raise ConfigError(
            "invalid calibration protocol",
            where="simulate_chain",
            expected="still_s ≥ 0.5 s and n_swings an integer ≥ 0",
            found=f"still_s={still_s!r}, n_swings={n_swings!r}",
        )
    if not isinstance(end_swings, int) or end_swings < 0:
        raise ConfigError(
            "invalid closing calibration", where="simulate_chain", expected="end_swings an integer ≥ 0",
            found=repr(end_swings),
        )  # fmt: skip
    min_s = still_s + 3.5 * n_swings + 2.0 + ((2 * still_s + 3.3 * end_swings + 1.0) if end_swings else 0.0)
    if not (np.isfinite(duration_s) and min_s <= duration_s <= 86_400):
        raise ConfigError(
            "invalid duration",
            where="simulate_chain",
            expected=f"{min_s:g} s ≤ duration ≤ 1 day (the calibration pose and swings fit)",
            found=f"{duration_s!r} s",
        )
    if not 0.0 <= mount_max_deg <= 90.0 or not 0.0 <= soft_tissue_deg <= 10.0:
        raise ConfigError(
            "invalid mounting or soft tissue",
            where="simulate_chain",
            expected="0 ≤ mount_max_deg ≤ 90 and 0 ≤ soft_tissue_deg ≤ 10",
            found=f"mount_max_deg={mount_max_deg!r}, soft_tissue_deg={soft_tissue_deg!r}",
        )
    sensor = SensorModel.typical() if sensor is None else sensor
    seeds = {"thigh": 1000 + 2 * int(seed), "shank": 1001 + 2 * int(seed)}
    seeds.update(dict(device_seeds or {}))
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 2]))
    protocol = _Protocol(float(duration_s), float(still_s), n_swings, rng, end_swings)
    chain = _Chain(protocol, 1.0 if side == "right" else -1.0, float(knee_coupling))

    rel_ns = device_clock_ns(int(round(duration_s * sample_rate_hz)), sample_rate_hz)
    t = rel_ns / NS_PER_S
    t0_ns = _start_time_ns(start_time)
    segs = chain.segments(t)
    knee = chain.knee_truth(t)
    body = quat_mul(_axis_quat(_Z, protocol.heading(t)[0]), _UPRIGHT)
    hip = _zxy_deg(quat_mul(quat_conj(body), segs["thigh"]))

    recordings: dict[str, Recording] = {}
    keeps: dict[str, np.ndarray] = {}
    mounts: dict[str, np.ndarray] = {}
    positions: dict[str, np.ndarray] = {}
    drawn: dict[str, Any] = {}
    # rms of a sum of K unit-amplitude sinusoids per axis is √(K/2)·a: a = rms / √(K/2)
    n_sines = 3
    amp = soft_tissue_deg * DEG / np.sqrt(n_sines / 2.0)
    for i, name in enumerate(SEGMENTS):
        e = rng.uniform(-mount_max_deg, mount_max_deg, 3) * DEG
        # ZYX Euler (yaw about the segment z, then y, then x) of the segment → sensor rotation
        mount = quat_mul(
            quat_from_rotvec(e[0] * _Z), quat_mul(quat_from_rotvec(e[1] * _Y), quat_from_rotvec(e[2] * _X))
        )
        if name == "thigh":
            pos = np.array([rng.uniform(-0.03, 0.06), -rng.uniform(0.15, 0.30), 0.08])
        else:
            pos = np.array([0.05, -rng.uniform(0.10, 0.25), rng.uniform(-0.02, 0.02)])
        if side == "left" and name == "thigh":
            pos[2] = -pos[2]  # lateral is −z on a left leg
        axis = rng.normal(size=3)
        tissue = {
            "freq_hz": rng.uniform(8.0, 15.0, (1, 3, n_sines)),
            "phase_rad": rng.uniform(0.0, 2 * np.pi, (1, 3, n_sines)),
            "amplitude_rad": np.full((1, 3, n_sines), WOBBLE_FRACTION * amp),
            "coupled_rad": soft_tissue_deg * DEG * axis / np.linalg.norm(axis),
        }
        traj = _SensorTrajectory(chain, name, mount, pos, tissue, float(duration_s))
        dseed = int(seeds[name])
        session_children = np.random.SeedSequence([int(seed), 10 + i]).spawn(5)
        device_children = np.random.SeedSequence([dseed, 1]).spawn(3)
        rngs = {
            nm: np.random.default_rng(ch)
            for nm, ch in zip(MEASURE_RNG_NAMES, session_children + device_children, strict=True)
        }
        episodes = tuple(disturbances or ())
        q, moving, meas = measure_trajectory(
            traj, t, sample_rate_hz, sensor, rngs, field_ut=field_ut, dip_deg=dip_deg, episodes=episodes
        )
        keep = meas.keep
        params = {
            "simulator": "omotion.simulation.chain",
            "segment": name,
            "side": side,
            "seed": int(seed),
            "device_seed": dseed,
            "sample_rate_hz": float(sample_rate_hz),
            "duration_s": float(duration_s),
            "sensor_model": sensor.to_dict(),
            "field_ut": float(field_ut),
            "dip_deg": float(dip_deg),
            **meas.device_params,
            "mounting_quat_wxyz": [float(x) for x in mount],
            "mounting_euler_zyx_deg": [float(x) for x in np.rad2deg(e)],
            "mounting_position_m": [float(x) for x in pos],
            **meas.sample_params,
        }
        time_ns = t0_ns + rel_ns[keep]
        info = SessionInfo(
            session=f"{subject}-chain-{name}",
            subject=subject,
            activity=f"two-segment leg ({side}): calibration pose, swings, walking, sitting",
            device=_DEVICE,
            serial=f"SIM-{dseed:05d}",
            firmware="simulator",
            start_time=start_time,
            start_time_ns=t0_ns,
            source_format="simulator",
            nominal_rate_hz=float(sample_rate_hz),
            measured_rate_hz=float(NS_PER_S / np.median(np.diff(time_ns))) if len(time_ns) > 1 else None,
            mag_rate_hz=float(sample_rate_hz),
            extra={"motion": "chain", "location": name, "side": side, "seed": str(int(seed))},
        )
        truth = Truth(quat=q[keep], movement=moving[keep], source="simulator", params=params)
        recordings[name] = Recording(
            time_ns=time_ns,
            acc=meas.acc[keep],
            gyr=meas.gyr[keep],
            mag=meas.mag[keep],
            info=info,
            truth=truth,
        )
        keeps[name] = keep
        mounts[name] = mount
        positions[name] = pos
        drawn[name] = {
            "device_seed": dseed,
            "mounting_euler_zyx_deg": params["mounting_euler_zyx_deg"],
            "mounting_position_m": params["mounting_position_m"],
        }
    return ChainSession(
        recordings=recordings,
        time_ns=t0_ns + rel_ns,
        keep=keeps,
        segment_quat=segs,
        mounting_quat=mounts,
        mounting_position_m=positions,
        joint_angles_deg=np.rad2deg(knee),
        hip_angles_deg=hip,
        side=side,
        phases=tuple(protocol.phases),
        params={
            "seed": int(seed),
            "side": side,
            "sample_rate_hz": float(sample_rate_hz),
            "duration_s": float(duration_s),
            "mount_max_deg": float(mount_max_deg),
            "soft_tissue_deg": float(soft_tissue_deg),
            "knee_coupling": float(knee_coupling),
            "protocol": protocol.params(),
            "sensors": drawn,
        },
    )
