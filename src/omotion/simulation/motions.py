"""Truth trajectories of the session simulator: orientation and linear acceleration versus time.

Every motion is a smooth function of continuous time ``t`` (seconds from the first sample):

* ``quat(t)``: (N, 4) wxyz, sensor → ENU, continuous in sign (never flipped to w ≥ 0, so that finite
  differences stay valid);
* ``omega_body(t)``: (N, 3) rad/s, the angular velocity in the sensor frame, ``ω = 2·vec(q* ⊗ q̇)``;
  exact for the keyframe motions, central finite differences of ``quat`` otherwise;
* ``linear_acc(t)``: (N, 3) m/s², ENU, the second derivative of the sensor's position (gravity not
  included).

Transitions use the quintic smoothstep ``S(s) = 10 s³ − 15 s⁴ + 6 s⁵``, whose first and second
derivatives vanish at both ends: orientation and position are C², so angular velocity and linear
acceleration are continuous (no infinite jerk at the start of a movement).

Motions and sensor mounting (heading drawn per seed unless stated):

=============== ===================================================================================
static          six poses, each sensor axis up and down (10 s holds, 3 s moves); the x-up/down
                poses are at pitch ±90° on purpose (Euler singular, quaternion fine)
rest            one pose (roll, pitch ~ N(0, 3°)) held still
paper-protocol  yaw 10°, roll 0, pitch held at 0 then stepped 30/60/70/80/85/89° about the sensor's y
                axis (:func:`paper_protocol_schedule`)
slow-rotation   level start; ±90/180° about sensor x, y, z (~34°/s peak), then 360° about z
fast-rotation   hand-held (8 cm lever): ±180° in 0.8 s about each axis (~420°/s), a ±360° tumble
figure8         hand-held (5 cm lever) sweep: full yaw and roll turns, pitch ±70°, rest at both ends
knee-flexion    seated, sensor on the front of the shin: x = knee axis (left), y up the shank, z
                forward; extension about −x, ~90° per repetition; roll = knee flexion angle
arm-raise       standing, sensor on the lateral right upper arm: x forward, y up the humerus, z
                lateral; abduction 140–155° about −x; roll = 90° − abduction
jog             sacrum: x forward, y left, z up; 8° lean, per-step pitch/roll/yaw oscillation, 3 m/s
                on a gently curving path, vertical bounce with an impact harmonic (2–3 g peaks)
=============== ===================================================================================

All random choices of a motion (heading, repetition timing and amplitude) come from the generator
passed in, so a motion is deterministic for a seed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from ..conventions import (
    DEG,
    quat_conj,
    quat_from_euler,
    quat_from_rotvec,
    quat_mul,
    quat_rotate,
    quat_to_rotvec,
)

# --------------------------------------------------------------------------------------------------
# smooth profiles
# --------------------------------------------------------------------------------------------------


def smoothstep(s: np.ndarray) -> np.ndarray:
    """Quintic smoothstep of ``s`` clipped to [0, 1]: 0 → 1 with zero 1st and 2nd derivative at the ends."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10.0 + s * (-15.0 + 6.0 * s))


def smoothstep_rate(s: np.ndarray) -> np.ndarray:
    """dS/ds of :func:`smoothstep` (zero outside [0, 1])."""
    inside = (s > 0.0) & (s < 1.0)
    sc = np.clip(s, 0.0, 1.0)
    return np.where(inside, 30.0 * sc**2 * (1.0 - sc) ** 2, 0.0)


def smoothstep_accel(s: np.ndarray) -> np.ndarray:
    """d²S/ds² of :func:`smoothstep` (zero outside [0, 1])."""
    inside = (s > 0.0) & (s < 1.0)
    sc = np.clip(s, 0.0, 1.0)
    return np.where(inside, 60.0 * sc * (1.0 - sc) * (1.0 - 2.0 * sc), 0.0)


def smoothstep_integral(s: np.ndarray) -> np.ndarray:
    """∫₀ˢ S(u) du for s in [0, 1] (0.5 at s = 1), linear continuation beyond 1, 0 below 0."""
    sc = np.clip(s, 0.0, 1.0)
    inner = sc**4 * (2.5 + sc * (-3.0 + sc))
    return inner + np.maximum(np.asarray(s, dtype=float) - 1.0, 0.0)


def envelope(t: np.ndarray, start_s: float, stop_s: float, ramp_s: float) -> np.ndarray:
    """Smooth 0 → 1 → 0 window: rises over ``[start, start+ramp]``, falls over ``[stop−ramp, stop]``."""
    up = smoothstep((t - start_s) / ramp_s)
    down = 1.0 - smoothstep((t - (stop_s - ramp_s)) / ramp_s)
    return up * down


def envelope_rate(t: np.ndarray, start_s: float, stop_s: float, ramp_s: float) -> np.ndarray:
    """Time derivative (1/s) of :func:`envelope`."""
    su = (t - start_s) / ramp_s
    sd = (t - (stop_s - ramp_s)) / ramp_s
    return (smoothstep_rate(su) * (1.0 - smoothstep(sd)) - smoothstep(su) * smoothstep_rate(sd)) / ramp_s


def warped_time(t: np.ndarray, start_s: float, stop_s: float, ramp_s: float) -> np.ndarray:
    """∫ envelope dt from ``start_s``: a clock that starts and stops smoothly (C² in t)."""
    rise = ramp_s * smoothstep_integral((t - start_s) / ramp_s)
    fall = ramp_s * smoothstep_integral((t - (stop_s - ramp_s)) / ramp_s)
    return rise - fall


# --------------------------------------------------------------------------------------------------
# trajectories
# --------------------------------------------------------------------------------------------------


class Trajectory:
    """Base class: orientation q(t) and position p(t) of the sensor; derivatives by finite differences.

    Subclasses implement :meth:`quat` and, if the sensor translates, :meth:`position` (or override
    :meth:`linear_acc`). ``duration_s`` is the nominal length of the motion.
    """

    #: half-step (s) of the central difference for ω; small enough for < 1e-8 rad/s truncation error
    #: at 10 rad/s, large enough to keep rounding error ~1e-10 rad/s.
    omega_step_s = 1e-5
    #: half-step (s) of the second difference for the linear acceleration.
    acc_step_s = 1e-4

    def __init__(self, duration_s: float) -> None:
        self.duration_s = float(duration_s)

    def quat(self, t: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def position(self, t: np.ndarray) -> np.ndarray:
        """Sensor position (N, 3), m, ENU, relative to an arbitrary fixed origin."""
        return np.zeros((len(np.atleast_1d(t)), 3))

    def omega_body(self, t: np.ndarray) -> np.ndarray:
        """Angular velocity (N, 3), rad/s, sensor frame, by central differences of :meth:`quat`."""
        return omega_body_fd(self.quat, t, self.omega_step_s)

    def linear_acc(self, t: np.ndarray) -> np.ndarray:
        """Linear acceleration (N, 3), m/s², ENU: second central difference of :meth:`position`."""
        t = np.asarray(t, dtype=float)
        h = self.acc_step_s
        tp, tm = t + h, t - h
        hp, hm = tp - t, t - tm  # the steps actually represented in floating point
        pp, p0, pm = self.position(tp), self.position(t), self.position(tm)
        return 2.0 * ((pp - p0) / hp[:, None] - (p0 - pm) / hm[:, None]) / (hp + hm)[:, None]


def omega_body_fd(quat_fn: Callable[[np.ndarray], np.ndarray], t: np.ndarray, h: float) -> np.ndarray:
    """Sensor-frame angular velocity (N, 3) rad/s of ``quat_fn`` at ``t`` by central differences.

    ``ω = 2·vec(q* ⊗ q̇)`` with ``q̇ ≈ (q(t+h) − q(t−h)) / (t+h − (t−h))``. This is the slow generic
    reference; keyframe motions also have an exact rate (:meth:`KeyframeTrajectory.omega_body`).
    """
    t = np.asarray(t, dtype=float)
    tp, tm = t + h, t - h
    qdot = (quat_fn(tp) - quat_fn(tm)) / (tp - tm)[:, None]
    return 2.0 * quat_mul(quat_conj(quat_fn(t)), qdot)[:, 1:]


class KeyframeTrajectory(Trajectory):
    """Piecewise rotations about fixed sensor-frame axes, each with a smoothstep profile.

    Segment ``i`` lasts ``durations[i]`` s and rotates by the sensor-frame rotation vector
    ``rotvecs[i]`` (rad; zero = hold): ``q(t) = Q_i ⊗ exp(S(s)·rv_i)`` with ``s`` the fraction of the
    segment elapsed. The sensor-frame rate is then exactly ``Ṡ(s)/T_i · rv_i``. Rotation vectors may
    exceed π (a full turn is one segment). After the last segment the final orientation is held.

    ``lever_m``: the sensor's position (3,) m in its own frame relative to the fixed centre of rotation
    (a joint, the hand's grip); ``p(t) = R(t)·lever``, giving centripetal and tangential acceleration,
    exactly ``p̈ = R·(α × r + ω × (ω × r))`` with the sensor-frame ``α = S̈(s)/T_i² · rv_i``.
    """

    def __init__(
        self,
        q0: np.ndarray,
        durations: list[float],
        rotvecs: list[np.ndarray],
        lever_m: np.ndarray | None = None,
    ) -> None:
        self.q0 = np.asarray(q0, dtype=float) / np.linalg.norm(q0)
        self.durations = np.asarray(durations, dtype=float)
        self.rotvecs = np.asarray(rotvecs, dtype=float).reshape(-1, 3)
        if np.any(self.durations <= 0):
            raise ValueError("keyframe segments must have positive durations")
        super().__init__(float(self.durations.sum()))
        self.starts = np.concatenate([[0.0], np.cumsum(self.durations)[:-1]])
        qs = [self.q0]
        for rv in self.rotvecs[:-1]:
            qs.append(quat_mul(qs[-1], quat_from_rotvec(rv)))
        self.q_starts = np.array(qs)
        self.lever_m = None if lever_m is None else np.asarray(lever_m, dtype=float)

    def _locate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)
        idx = np.clip(np.searchsorted(self.starts, t, side="right") - 1, 0, len(self.starts) - 1)
        s = (t - self.starts[idx]) / self.durations[idx]
        return idx, s

    def quat(self, t: np.ndarray) -> np.ndarray:
        idx, s = self._locate(t)
        rv = smoothstep(s)[:, None] * self.rotvecs[idx]
        return quat_mul(self.q_starts[idx], quat_from_rotvec(rv))

    def omega_body(self, t: np.ndarray) -> np.ndarray:
        idx, s = self._locate(t)
        return (smoothstep_rate(s) / self.durations[idx])[:, None] * self.rotvecs[idx]

    def position(self, t: np.ndarray) -> np.ndarray:
        if self.lever_m is None:
            return super().position(t)
        return quat_rotate(self.quat(t), self.lever_m)

    def angular_acc_body(self, t: np.ndarray) -> np.ndarray:
        """Angular acceleration (N, 3), rad/s², sensor frame (exact)."""
        idx, s = self._locate(t)
        return (smoothstep_accel(s) / self.durations[idx] ** 2)[:, None] * self.rotvecs[idx]

    def linear_acc(self, t: np.ndarray) -> np.ndarray:
        if self.lever_m is None:
            return np.zeros((len(np.atleast_1d(t)), 3))
        r = self.lever_m
        w = self.omega_body(t)
        body = np.cross(self.angular_acc_body(t), r) + np.cross(w, np.cross(w, r))
        return quat_rotate(self.quat(t), body)


class KeyframeBuilder:
    """Collects keyframe segments: ``hold``, ``rotate`` (sensor-frame axis) and ``to`` (a target pose)."""

    def __init__(self, q0: np.ndarray) -> None:
        self.q0 = np.asarray(q0, dtype=float)
        self.q = self.q0.copy()
        self.durations: list[float] = []
        self.rotvecs: list[np.ndarray] = []

    @property
    def t_s(self) -> float:
        return float(sum(self.durations))

    def hold(self, duration_s: float) -> KeyframeBuilder:
        return self.rotate(np.zeros(3), duration_s)

    def rotate(self, rotvec_rad: np.ndarray, duration_s: float) -> KeyframeBuilder:
        rv = np.asarray(rotvec_rad, dtype=float)
        self.durations.append(float(duration_s))
        self.rotvecs.append(rv)
        self.q = quat_mul(self.q, quat_from_rotvec(rv))
        return self

    def to(self, q_target: np.ndarray, duration_s: float) -> KeyframeBuilder:
        """Rotate along the shorter path to ``q_target`` (wxyz sensor → ENU)."""
        return self.rotate(quat_to_rotvec(quat_mul(quat_conj(self.q), q_target)), duration_s)

    def build(self, lever_m: np.ndarray | None = None) -> KeyframeTrajectory:
        return KeyframeTrajectory(self.q0, self.durations, self.rotvecs, lever_m)


class EulerTrajectory(Trajectory):
    """Orientation from smooth roll/pitch/yaw functions of time (rad, intrinsic z-y'-x'').

    The position is ``position_fn(t)`` (m, ENU) or, with ``lever_m``, ``R(t)·lever`` about a fixed
    centre of rotation; ``extra_acc_fn(t)`` (m/s², ENU) adds translation that has no closed-form
    position (a run along a curving path). The parametrisation must stay away from |pitch| = 90°.
    """

    def __init__(
        self,
        duration_s: float,
        euler_fn: Callable[[np.ndarray], tuple[np.ndarray, ...]],
        position_fn: Callable[[np.ndarray], np.ndarray] | None = None,
        extra_acc_fn: Callable[[np.ndarray], np.ndarray] | None = None,
        lever_m: np.ndarray | None = None,
    ) -> None:
        super().__init__(duration_s)
        self._euler = euler_fn
        if lever_m is not None:
            lever = np.asarray(lever_m, dtype=float)

            def position_fn(t: np.ndarray) -> np.ndarray:
                return quat_rotate(self.quat(t), lever)

        self._position = position_fn
        self._extra_acc = extra_acc_fn

    def quat(self, t: np.ndarray) -> np.ndarray:
        roll, pitch, yaw = self._euler(np.asarray(t, dtype=float))
        return quat_from_euler(roll, pitch, yaw)

    def position(self, t: np.ndarray) -> np.ndarray:
        if self._position is None:
            return super().position(t)
        return self._position(np.asarray(t, dtype=float))

    def linear_acc(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        acc = super().linear_acc(t) if self._position is not None else np.zeros((len(t), 3))
        if self._extra_acc is not None:
            acc = acc + self._extra_acc(t)
        return acc


# --------------------------------------------------------------------------------------------------
# the paper's protocol
# --------------------------------------------------------------------------------------------------


class ScheduleSegment(NamedTuple):
    """One hold of the paper protocol: the true pitch (deg) held from ``start_s`` to ``stop_s``."""

    start_s: float
    stop_s: float
    pitch_deg: float


#: Pitch levels of the paper's Table I (30/60/70°) extended towards the singularity.
PAPER_PITCH_LEVELS_DEG: tuple[float, ...] = (30.0, 60.0, 70.0, 80.0, 85.0, 89.0)
#: The true yaw of the paper's protocol, degrees.
PAPER_YAW_DEG = 10.0
PAPER_HOLD_S = 20.0
PAPER_TRANSITION_S = 4.0


def paper_protocol_schedule(
    duration_s: float | None = None,
    *,
    levels_deg: tuple[float, ...] = PAPER_PITCH_LEVELS_DEG,
    transition_s: float = PAPER_TRANSITION_S,
) -> tuple[ScheduleSegment, ...]:
    """The holds of the paper protocol: pitch 0° first, then each level of ``levels_deg``.

    Yaw is held at :data:`PAPER_YAW_DEG` and roll at 0 throughout; between holds the pitch moves in
    ``transition_s`` seconds (smoothstep, about the sensor's y axis). All holds have the same length:
    ``(duration_s − len(levels)·transition_s) / (len(levels) + 1)``; the default duration gives
    :data:`PAPER_HOLD_S` s holds (164 s for the six default levels).

    Returns
    -------
    tuple of ScheduleSegment
        ``(start_s, stop_s, pitch_deg)`` per hold, in time order, times in s from the first sample.
    """
    levels = tuple(float(v) for v in levels_deg)
    if not levels:
        raise ValueError("paper_protocol_schedule: expected at least one pitch level, found none")
    if any(abs(v) > 90.0 for v in levels):
        raise ValueError(f"paper_protocol_schedule: expected pitch levels within ±90°, found {levels}")
    n_hold = len(levels) + 1
    if duration_s is None:
        duration_s = n_hold * PAPER_HOLD_S + len(levels) * transition_s
    hold_s = (float(duration_s) - len(levels) * transition_s) / n_hold
    if hold_s < 1.0:
        raise ValueError(
            f"paper_protocol_schedule: duration {duration_s} s is too short; expected at "
            f"least {n_hold + len(levels) * transition_s:.1f} s for holds of 1 s"
        )
    segs = []
    t = 0.0
    for i, pitch in enumerate((0.0,) + levels):
        if i:
            t += transition_s
        segs.append(ScheduleSegment(t, t + hold_s, pitch))
        t += hold_s
    return tuple(segs)


# --------------------------------------------------------------------------------------------------
# motion builders: (duration_s, rng) -> (trajectory, motion params)
# --------------------------------------------------------------------------------------------------

_X, _Y, _Z = np.eye(3)


def _repeat_count(duration_s: float, pattern_s: float) -> tuple[int, float]:
    """Repetitions of a pattern for ``duration_s`` and the time scale (≥ 1) that makes them fit.

    Never faster than designed (the speeds are the motion's character): a session shorter than one
    pattern is the pattern cut short; a longer one repeats it, slowed by less than 2× to fit exactly.
    """
    if duration_s < pattern_s:
        return 1, 1.0
    n = int(duration_s // pattern_s)
    return n, duration_s / (n * pattern_s)


def _level(yaw_rad: float) -> np.ndarray:
    return quat_from_euler(0.0, 0.0, yaw_rad)


def build_static(duration_s: float, rng: np.random.Generator) -> tuple[Trajectory, dict[str, Any]]:
    """The truth trajectory of six poses, each sensor axis up and down (10 s holds, 3 s moves), ``duration_s``
    long (s), and its motion parameters for the truth file (heading, repetitions, ...: names with unit
    suffixes).
    """
    heading = rng.uniform(0.0, 2 * np.pi)
    poses_deg = [(0, 0), (180, 0), (90, 0), (-90, 0), (0, 90), (0, -90)]  # (roll, pitch): each axis up/down
    hold, move = 10.0, 3.0
    pattern = hold + (len(poses_deg) - 1) * (move + hold) + move
    n, k = _repeat_count(duration_s, pattern)
    quats = [quat_from_euler(r * DEG, p * DEG, heading) for r, p in poses_deg]
    b = KeyframeBuilder(quats[0])
    holds = []
    for _ in range(n):
        for i, q in enumerate(quats):
            if i:
                b.to(q, move * k)
            holds.append((b.t_s, b.t_s + hold * k, *poses_deg[i]))
            b.hold(hold * k)
        b.to(quats[0], move * k)
    params = {
        "heading_deg": float(np.rad2deg(heading)),
        "holds": [
            {"start_s": a, "stop_s": min(z, duration_s), "roll_deg": r, "pitch_deg": p}
            for a, z, r, p in holds
            if a < duration_s
        ],
    }
    return b.build(), params


def build_rest(duration_s: float, rng: np.random.Generator) -> tuple[Trajectory, dict[str, Any]]:
    """The truth trajectory of one pose (roll, pitch ~ N(0, 3°)) held still, ``duration_s`` long (s), and its
    motion parameters for the truth file (heading, repetitions, ...: names with unit suffixes).
    """
    roll, pitch = rng.normal(0.0, 3.0 * DEG, 2)
    heading = rng.uniform(0.0, 2 * np.pi)
    b = KeyframeBuilder(quat_from_euler(roll, pitch, heading)).hold(duration_s)
    return b.build(), {
        "roll_deg": float(np.rad2deg(roll)),
        "pitch_deg": float(np.rad2deg(pitch)),
        "heading_deg": float(np.rad2deg(heading)),
    }


def build_paper_protocol(
    duration_s: float, rng: np.random.Generator, *, levels_deg: tuple[float, ...] = PAPER_PITCH_LEVELS_DEG
) -> tuple[Trajectory, dict[str, Any]]:
    """The truth trajectory of the paper's protocol: yaw 10°, pitch held at 0 then stepped up to
    ``levels_deg``, ``duration_s`` long (s), and its motion parameters for the truth file (heading,
    repetitions, ...: names with unit suffixes).
    """
    sched = paper_protocol_schedule(duration_s, levels_deg=levels_deg)
    yaw = PAPER_YAW_DEG * DEG
    b = KeyframeBuilder(quat_from_euler(0.0, sched[0].pitch_deg * DEG, yaw))
    prev = sched[0]
    b.hold(prev.stop_s - prev.start_s)
    for seg in sched[1:]:
        # pitch about the sensor's y axis keeps yaw and roll exactly (intrinsic z-y'-x'')
        b.rotate((seg.pitch_deg - prev.pitch_deg) * DEG * _Y, seg.start_s - prev.stop_s)
        b.hold(seg.stop_s - seg.start_s)
        prev = seg
    return b.build(), {"yaw_deg": PAPER_YAW_DEG, "roll_deg": 0.0, "schedule": [list(s) for s in sched]}


def build_slow_rotation(duration_s: float, rng: np.random.Generator) -> tuple[Trajectory, dict[str, Any]]:
    """The truth trajectory of ±90/180° about sensor x, y, z (~34°/s peak), then 360° about z, ``duration_s``
    long (s), and its motion parameters for the truth file (heading, repetitions, ...: names with unit
    suffixes).
    """
    heading = rng.uniform(0.0, 2 * np.pi)
    pattern = 5.0 + 3 * (5 + 2 + 8 + 2 + 5 + 2) + 16.0 + 3.0
    n, k = _repeat_count(duration_s, pattern)
    b = KeyframeBuilder(_level(heading))
    for _ in range(n):
        b.hold(5.0 * k)
        for axis in (_X, _Y, _Z):
            b.rotate(np.pi / 2 * axis, 5 * k).hold(2 * k).rotate(-np.pi * axis, 8 * k).hold(2 * k)
            b.rotate(np.pi / 2 * axis, 5 * k).hold(2 * k)
        b.rotate(2 * np.pi * _Z, 16.0 * k).hold(3.0 * k)
    return b.build(), {
        "heading_deg": float(np.rad2deg(heading)),
        "repetitions": n,
        "axes": "sensor x, y, z: +90°, −180°, +90°; then 360° about z",
    }


def build_fast_rotation(duration_s: float, rng: np.random.Generator) -> tuple[Trajectory, dict[str, Any]]:
    """The truth trajectory of hand-held ±180° in 0.8 s about each axis (~420°/s) and a ±360° tumble,
    ``duration_s`` long (s), and its motion parameters for the truth file (heading, repetitions, ...: names
    with unit suffixes).
    """
    heading = rng.uniform(0.0, 2 * np.pi)
    turn = 0.8
    diag = np.ones(3) / np.sqrt(3.0)
    pattern = 3.0 + 3 * (6 * turn + 1.0) + 2 * 1.5 + 3.0
    n, k = _repeat_count(duration_s, pattern)
    b = KeyframeBuilder(_level(heading))
    for _ in range(n):
        b.hold(3.0 * k)
        for axis in (_X, _Y, _Z):
            for _rep in range(3):
                b.rotate(np.pi * axis, turn * k).rotate(-np.pi * axis, turn * k)
            b.hold(1.0 * k)
        b.rotate(2 * np.pi * diag, 1.5 * k).rotate(-2 * np.pi * diag, 1.5 * k).hold(3.0 * k)
    lever = np.array([0.08, 0.02, 0.0])  # held in the hand, 8 cm from the wrist's centre of rotation
    return b.build(lever), {
        "heading_deg": float(np.rad2deg(heading)),
        "repetitions": n,
        "lever_m": lever.tolist(),
        "axes": "sensor x, y, z: ±180° ×3 each; then ±360° about (1,1,1)",
    }


def build_figure8(duration_s: float, rng: np.random.Generator) -> tuple[Trajectory, dict[str, Any]]:
    """The truth trajectory of a hand-held figure-8 sweep: full yaw and roll turns, pitch ±70°, rest at both
    ends, ``duration_s`` long (s), and its motion parameters for the truth file (heading, repetitions, ...:
    names with unit suffixes).
    """
    heading = rng.uniform(0.0, 2 * np.pi)
    phase = rng.uniform(0.0, 2 * np.pi, 2)
    rest = min(3.0, duration_s / 10.0)
    ramp = min(2.0, duration_s / 10.0)
    t_yaw, t_pitch, t_roll = 20.0, 13.0, 7.3  # s per cycle, incommensurate so the sweep covers SO(3)
    pitch_amp = 70.0 * DEG

    def euler(t):
        tau = warped_time(t, rest, duration_s - rest, ramp)
        yaw = heading + 2 * np.pi * tau / t_yaw
        # |pitch| ≤ 70°: the parametrisation stays away from the Euler singularity, so q(t) is smooth
        pitch = pitch_amp * np.sin(2 * np.pi * tau / t_pitch + phase[0])
        roll = 2 * np.pi * tau / t_roll + 0.3 * np.sin(2 * np.pi * tau / 5.1 + phase[1])
        return roll - 0.3 * np.sin(phase[1]), pitch, yaw

    lever = np.array([0.05, 0.0, 0.0])  # hand-held, 5 cm from the wrist
    traj = EulerTrajectory(duration_s, euler, lever_m=lever)
    return traj, {
        "heading_deg": float(np.rad2deg(heading)),
        "rest_s": rest,
        "lever_m": lever.tolist(),
        "cycle_s": {"yaw": t_yaw, "pitch": t_pitch, "roll": t_roll},
    }


def _rep_motion(
    duration_s: float,
    rng: np.random.Generator,
    *,
    q_rest: np.ndarray,
    axis: np.ndarray,
    amp_deg: tuple[float, float],
    up_s: float,
    top_s: float,
    down_s: float,
    rest_s: float,
    lead_s: float,
    tail_s: float,
    lever: np.ndarray,
) -> tuple[Trajectory, list[dict[str, float]]]:
    rep_s = up_s + top_s + down_s + rest_s
    n = max(1, int((duration_s - lead_s - tail_s + rest_s) // rep_s))
    jit = rng.uniform(0.85, 1.15, (n, 4))
    amps = rng.uniform(*amp_deg, n)
    plan = [(up_s * j[0], top_s * j[1], down_s * j[2], rest_s * j[3]) for j in jit]
    plan[-1] = plan[-1][:3] + (0.0,)
    k = (duration_s - lead_s - tail_s) / sum(map(sum, plan))  # scale so the reps fill the duration
    b = KeyframeBuilder(q_rest).hold(lead_s)
    reps = []
    for (u, h, d, r), a in zip(plan, amps, strict=True):
        start = b.t_s
        b.rotate(a * DEG * axis, u * k)
        peak = b.t_s
        b.hold(h * k).rotate(-a * DEG * axis, d * k)
        reps.append({"start_s": start, "peak_s": peak, "stop_s": b.t_s, "amplitude_deg": float(a)})
        if r > 0:
            b.hold(r * k)
    b.hold(tail_s)
    return b.build(lever), reps


def _mount(x_axis: np.ndarray, y_axis: np.ndarray) -> np.ndarray:
    """Quaternion sensor → ENU of a sensor whose x and y axes point along the given ENU directions."""
    from scipy.spatial.transform import Rotation

    x = np.asarray(x_axis, dtype=float)
    y = np.asarray(y_axis, dtype=float)
    m = np.column_stack([x, y, np.cross(x, y)])
    return np.roll(Rotation.from_matrix(m).as_quat(), 1)


def _repetition_exercise(
    duration_s: float,
    rng: np.random.Generator,
    x_axis: Callable[[float], np.ndarray],
    timing: tuple[tuple[float, float], tuple[float, float, float, float], float, float],
    lever: np.ndarray,
    anatomy: dict[str, Any],
    note: str,
) -> tuple[Trajectory, dict[str, Any]]:
    """Repetitions of one rotation about the sensor's −x axis from a rest pose whose sensor x axis is
    ``x_axis(heading)`` (ENU, horizontal) and y axis up, at a heading drawn uniform in [0, 2π).

    ``timing``: the amplitude range (degrees), the (up, top, down, rest) phase lengths of one
    repetition (s, each jittered ±15 %), and the longest lead and tail holds (s; at most an eighth and
    a tenth of ``duration_s``). ``lever`` (3,) m, sensor frame, from the centre of rotation.
    ``anatomy``: the truth file's joint and segment entries; ``note``: how the angle reads.
    """
    amp_deg, (up_s, top_s, down_s, rest_s), lead_max_s, tail_max_s = timing
    heading = rng.uniform(0.0, 2 * np.pi)
    traj, reps = _rep_motion(
        duration_s,
        rng,
        q_rest=_mount(x_axis(heading), _Z),
        axis=-_X,
        amp_deg=amp_deg,
        up_s=up_s,
        top_s=top_s,
        down_s=down_s,
        rest_s=rest_s,
        lead_s=min(lead_max_s, duration_s / 8),
        tail_s=min(tail_max_s, duration_s / 10),
        lever=lever,
    )
    return traj, {
        "heading_deg": float(np.rad2deg(heading)),
        **anatomy,
        "axis_sensor": [-1.0, 0.0, 0.0],
        "lever_m": lever.tolist(),
        "repetitions": reps,
        "note": note,
    }


def build_knee_flexion(duration_s: float, rng: np.random.Generator) -> tuple[Trajectory, dict[str, Any]]:
    """The truth trajectory of seated knee flexion, ~90° per repetition, sensor on the front of the shin,
    ``duration_s`` long (s), and its motion parameters for the truth file (heading, repetitions, ...: names
    with unit suffixes).
    """
    # seated, shank hanging: sensor on the front of the shin, x along the knee axis (to the left),
    # y up the shank, z forward (out of the skin). Roll is then the knee flexion angle: 90° hanging,
    # 0° with the leg straight; pitch stays 0, far from the Euler singularity. Extension swings the
    # foot forward and up: a rotation about the sensor's −x axis. Lever: 25 cm below the knee, 4 cm in
    # front of its axis.
    return _repetition_exercise(
        duration_s,
        rng,
        lambda heading: np.array([-np.sin(heading), np.cos(heading), 0.0]),  # left
        ((84.0, 96.0), (1.5, 0.5, 1.5, 1.5), 5.0, 3.0),
        np.array([0.0, -0.25, 0.04]),
        {"joint": "knee", "segment": "shank", "rest_knee_flexion_deg": 90.0},
        "amplitude = knee extension from 90° flexion (shank hanging); knee flexion = 90° − swing = roll",
    )


def build_arm_raise(duration_s: float, rng: np.random.Generator) -> tuple[Trajectory, dict[str, Any]]:
    """The truth trajectory of standing arm abduction to 140–155°, sensor on the lateral right upper arm,
    ``duration_s`` long (s), and its motion parameters for the truth file (heading, repetitions, ...: names
    with unit suffixes).
    """
    # standing, right arm hanging: sensor on the lateral upper arm, x forward (the abduction axis), y up
    # the humerus, z lateral (out of the skin). Roll = 90° − abduction (90° → −60° for 150°), pitch 0.
    # Abduction lifts the arm sideways: a rotation about the sensor's −x axis. Lever: 15 cm below the
    # shoulder's centre, 5 cm lateral.
    return _repetition_exercise(
        duration_s,
        rng,
        lambda heading: np.array([np.cos(heading), np.sin(heading), 0.0]),  # forward
        ((140.0, 155.0), (2.5, 1.0, 2.5, 2.0), 4.0, 2.0),
        np.array([0.0, -0.15, 0.05]),
        {"joint": "shoulder", "segment": "upper arm", "side": "right"},
        "amplitude = shoulder abduction from the arm hanging; abduction = 90° − roll",
    )


def build_jog(duration_s: float, rng: np.random.Generator) -> tuple[Trajectory, dict[str, Any]]:
    """The truth trajectory of jogging (~2.8 steps/s, 3 m/s), with its linear acceleration, ``duration_s``
    long (s), and its motion parameters for the truth file (heading, repetitions, ...: names with unit
    suffixes).
    """
    heading0 = rng.uniform(0.0, 2 * np.pi)
    f = rng.uniform(2.7, 2.9)  # steps per second
    ph = rng.uniform(0.0, 2 * np.pi, 3)
    speed = 3.0  # m/s
    stand = min(5.0, duration_s / 8)
    ramp = min(3.0, duration_s / 10)
    t0, t1 = stand, duration_s - stand
    turn_amp, turn_s = 25.0 * DEG, 40.0  # the path curves gently
    # sensor on the sacrum: x forward, y left, z up; forward lean 8° while running
    lean, pitch_osc, roll_osc, yaw_osc = 8.0 * DEG, 3.0 * DEG, 4.0 * DEG, 5.0 * DEG

    # the path curves only while running: heading follows the run's own smoothly started clock
    def heading(t):
        return heading0 + turn_amp * np.sin(2 * np.pi * warped_time(t, t0, t1, ramp) / turn_s)

    def heading_rate(t):
        tau = warped_time(t, t0, t1, ramp)
        return turn_amp * 2 * np.pi / turn_s * np.cos(2 * np.pi * tau / turn_s) * envelope(t, t0, t1, ramp)

    def euler(t):
        e = envelope(t, t0, t1, ramp)
        w = 2 * np.pi * f * t
        roll = e * roll_osc * np.sin(w / 2 + ph[0])
        pitch = e * (lean + pitch_osc * np.sin(w + ph[1]))
        yaw = heading(t) + e * yaw_osc * np.sin(w / 2 + ph[2])
        return roll, pitch, yaw

    def position(t):
        # oscillation about the path: vertical bounce per step (with an impact harmonic), fore-aft
        # surge per step, lateral sway per stride
        e = envelope(t, t0, t1, ramp)
        w = 2 * np.pi * f * t
        h = heading(t)
        fwd = np.stack([np.cos(h), np.sin(h), np.zeros_like(h)], axis=-1)
        lat = np.stack([-np.sin(h), np.cos(h), np.zeros_like(h)], axis=-1)
        up = 0.035 * np.cos(w) + 0.008 * np.cos(2 * w + ph[1])
        surge = 0.012 * np.sin(w + ph[2])
        sway = 0.02 * np.sin(w / 2 + ph[0])
        return e[:, None] * (surge[:, None] * fwd + sway[:, None] * lat + up[:, None] * _Z)

    def path_acc(t):
        # the run along the curving path: v̇·d + v·ḣ·d⊥ with v = speed·envelope
        e = envelope(t, t0, t1, ramp)
        de = envelope_rate(t, t0, t1, ramp)
        h = heading(t)
        fwd = np.stack([np.cos(h), np.sin(h), np.zeros_like(h)], axis=-1)
        lat = np.stack([-np.sin(h), np.cos(h), np.zeros_like(h)], axis=-1)
        return speed * (de[:, None] * fwd + (e * heading_rate(t))[:, None] * lat)

    traj = EulerTrajectory(duration_s, euler, position, path_acc)
    return traj, {
        "heading_deg": float(np.rad2deg(heading0)),
        "step_rate_hz": float(f),
        "speed_mps": speed,
        "segment": "sacrum",
        "jog_start_s": t0,
        "jog_stop_s": t1,
        "ramp_s": ramp,
    }


@dataclass(frozen=True)
class MotionSpec:
    """A simulated motion: its description, default duration and trajectory builder."""

    name: str
    description: str
    default_duration_s: float
    build: Callable[..., tuple[Trajectory, dict[str, Any]]]
    min_duration_s: float = 2.0
    #: keyword options the builder accepts besides (duration_s, rng)
    options: tuple[str, ...] = ()


MOTION_SPECS: dict[str, MotionSpec] = {
    s.name: s
    for s in (
        MotionSpec(
            "static",
            "static poses: each sensor axis up and down, 10 s holds, 3 s moves",
            78.0,
            build_static,
            10.0,
        ),
        MotionSpec("rest", "one pose held still (gyro bias, noise floor)", 60.0, build_rest),
        MotionSpec(
            "paper-protocol",
            "the paper's protocol: yaw 10°, pitch held at 0 then stepped to 30/60/70/80/85/89°",
            164.0,
            build_paper_protocol,
            13.0,
            ("levels_deg",),
        ),
        MotionSpec(
            "slow-rotation",
            "slow rotations about each sensor axis (±90/180°, ~34°/s peak), then a full turn about up",
            96.0,
            build_slow_rotation,
            10.0,
        ),
        MotionSpec(
            "fast-rotation",
            "fast hand-held rotations about each axis (±180° in 0.8 s, ~420°/s peak) and a tumble",
            30.0,
            build_fast_rotation,
            10.0,
        ),
        MotionSpec(
            "figure8",
            "figure-8 magnetometer calibration sweep covering most of the sphere of directions",
            60.0,
            build_figure8,
            10.0,
        ),
        MotionSpec(
            "knee-flexion",
            "seated knee extension/flexion repetitions, sensor on the shank (~90° swing about one axis)",
            60.0,
            build_knee_flexion,
            8.0,
        ),
        MotionSpec(
            "arm-raise",
            "shoulder abduction repetitions 0→~150°, sensor on the upper arm",
            90.0,
            build_arm_raise,
            10.0,
        ),
        MotionSpec(
            "jog",
            "jogging on a gently curving path, sensor on the sacrum, ~2.8 steps/s, strong "
            "linear acceleration",
            60.0,
            build_jog,
            10.0,
        ),
    )
}
