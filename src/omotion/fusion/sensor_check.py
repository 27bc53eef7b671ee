"""Sensor check before fusion: the accelerometer and the gyroscope measure what their units say.

A unit or axis mistake in an export (``gyr_unit: rad/s`` on a file in °/s, a profile with one axis of
the wrong sign, an accelerometer in g declared as m/s²) passes every check of the file's form: the
numbers are finite, the rows complete, the rate right. The filters then run, and the orientation is
wrong while the run exits 0 — measured on a simulated knee session: the gyroscope read as rad/s where
it was in °/s gave a range of motion of 5,532° and a repetition amplitude of 5,352°, the gyroscope in
rad/s read as °/s 15° instead of 95° and no repetition, one gyroscope axis of the wrong sign 59°
instead of 91° per repetition. This module is the one check of the sensors' physics, run once by
:func:`omotion.fusion.api.prepare_inputs` for every filter and command.

**Gravity** (``acc``). At the recording's still poses the accelerometer measures gravity alone:
``|a| = g``. Their median norm outside ``[acc_min_g, acc_max_g]`` g (0.5-2) is no sensor's error but a
unit's, refused with the unit the numbers fit (m/s² read as g reads 9.81 g, g read as m/s² 0.10 g).

**The gyroscope against the accelerometer** (``gyr``). Between two still poses ``i`` and ``j`` the
sensor turned by ``R_ij``, the integral of the gyroscope over the time between them; gravity is the
same earth vector at both, so its direction in the sensor frame must come out as ``g_j = R_ijᵀ g_i``.
Both directions come from the accelerometer at rest, where there is no linear acceleration, so this
holds during any motion in between, fast or slow, translation included; the gyroscope's bias is
taken from the still poses themselves (its median there), so a bias does not count against it over
the gaps allowed (``max_gap_s``). The angle between the predicted and the measured ``g_j`` is the
pair's residual. A pair is informative when gravity turned, as measured or as predicted, by more than
``min_turn_deg``: a rotation about the vertical alone tells nothing here. With at least
``min_pairs`` informative pairs, a median residual above ``max_residual_deg`` is refused. Measured
(docs/decisions.md, "The sensor check"): on simulated sessions with holds (knee-flexion, arm-raise,
slow-rotation, static) the median residual is 0.2-1.4°; with the gyroscope's unit or
one axis's sign wrong it is 54-171°; on the 14 BROAD trials, whose still poses are at their start and
end, no pair is informative bar one (11.3°, BROAD 11: a 150 s gap), so the check passes them without a
verdict. A refusal names the transformation that fits the data (°/s and rad/s confused, an axis's
sign, two axes swapped) when one does (its residual ≤ ``explain_deg``).

**What it cannot see**: a session with no two still poses (continuous motion: jogging, most of the
BROAD trials' middles) or none apart by a turn of gravity (poses that differ by a heading only) is
"not checked" (``verdict = "inconclusive"``), never refused: the check refuses only what it measured.
A gyroscope error about the vertical axis only (the rotation gravity cannot see) passes it too.

The check is switched off, with its thresholds, in ``configs/fusion/sensor_check.toml`` (``enabled =
false`` in a site's ``$OMOTION_CONFIG_DIR``) for a sensor that really moves in a way this model does
not describe.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from .._spill import release_rows
from ..config import find_config, load_toml, reject_unknown_keys
from ..conventions import (
    NS_PER_S,
    STANDARD_GRAVITY,
    quat_conj,
    quat_mul,
    quat_normalize,
    quat_rotate,
)
from ..errors import ConfigError, FusionError
from ..records import Recording

CONFIG_NAME = "fusion/sensor_check.toml"


@dataclass(frozen=True)
class SensorCheckParams:
    """Thresholds of the sensor check (``configs/fusion/sensor_check.toml``; module docstring).

    Attributes
    ----------
    enabled
        False: no check, for a sensor that moves as this model does not describe (default True).
    bin_s
        Length of the bins of the still-pose search (the accelerometer's mean and spread per bin), s
        (default 0.1).
    still_std_g
        A still bin: every accelerometer axis's standard deviation below this, g (default 0.02) ...
    still_norm_tol
        ... its norm within this fraction of the recording's gravity, 1 (default 0.03) ...
    still_turn_deg
        ... and its direction within this angle of both neighbours' (5°/s at 0.1 s bins), deg
        (default 0.5).
    still_min_bins
        Bins in a still pose, at least, count (default 3).
    acc_min_g
        Gravity's norm at the still poses must be at least this, g (default 0.5).
    acc_max_g
        ... and at most this, g (default 2).
    max_gap_s
        Two still poses further apart than this are not paired (the bias drift), s (default 300).
    min_turn_deg
        A pair is informative when gravity turned (measured or predicted) by more than this, deg
        (default 10).
    min_pairs
        Informative pairs needed for a verdict on the gyroscope, count (default 3).
    max_residual_deg
        Median residual of the informative pairs above which the gyroscope is refused, deg (default 20).
    max_pairs
        Pairs used at the most, spread over the recording (a day-long one has thousands), count
        (default 60).
    explain_deg
        A transformation of the gyroscope "explains" the data when its median residual is below this,
        deg (default 5).
    """

    enabled: bool = True
    bin_s: float = 0.1
    still_std_g: float = 0.02
    still_norm_tol: float = 0.03
    still_turn_deg: float = 0.5
    still_min_bins: int = 3
    acc_min_g: float = 0.5
    acc_max_g: float = 2.0
    max_gap_s: float = 300.0
    min_turn_deg: float = 10.0
    min_pairs: int = 3
    max_residual_deg: float = 20.0
    max_pairs: int = 60
    explain_deg: float = 5.0

    def __post_init__(self) -> None:
        positive = [f.name for f in fields(self) if f.name != "enabled" and not getattr(self, f.name) > 0]
        if positive or not self.acc_min_g < self.acc_max_g:
            raise ConfigError(
                "sensor check parameters out of range",
                where=CONFIG_NAME,
                expected="every threshold > 0 and acc_min_g < acc_max_g",
                found=", ".join(f"{n} = {getattr(self, n)!r}" for n in positive)
                or f"acc_min_g = {self.acc_min_g}, acc_max_g = {self.acc_max_g}",
            )


def load_params(overrides: Mapping[str, Any] | None = None) -> SensorCheckParams:
    """The check's parameters: the config file's, then ``overrides`` (unknown keys refused)."""
    path = find_config(CONFIG_NAME)
    values: dict[str, Any] = dict(load_toml(path)) if path is not None else {}
    values.update(overrides or {})
    allowed = [f.name for f in fields(SensorCheckParams)]
    reject_unknown_keys(values, allowed, where=str(path or CONFIG_NAME), error=ConfigError)
    return SensorCheckParams(**values)


@dataclass(frozen=True)
class SensorCheck:
    """What the check measured (:func:`check_sensors`).

    ``verdict``: ``"ok"`` (measured and consistent), ``"inconclusive"`` (too few still poses or
    informative pairs to judge the gyroscope; gravity checked when a still pose exists), ``"failed"``
    (``problem`` says what), ``"off"`` (disabled).
    """

    verdict: str
    gravity_g: float | None = None
    still_poses: int = 0
    pairs: int = 0
    informative_pairs: int = 0
    median_residual_deg: float | None = None
    median_turn_deg: float | None = None
    explanation: str | None = None
    problem: str | None = None
    expected: str | None = None
    found: str | None = None


def _still_poses(rec: Recording, p: SensorCheckParams) -> tuple[list[tuple[int, int]], np.ndarray, float]:
    """Sample spans ``(lo, hi)`` of the still poses, their gravity directions (K, 3), gravity's norm."""
    t = np.asarray(rec.time_ns, dtype=np.int64)
    acc = np.asarray(rec.acc, dtype=float)
    bin_ns = max(int(p.bin_s * NS_PER_S), 1)
    cnt, s1, s2 = _bin_sums(t, acc, bin_ns)
    nb = len(cnt)
    c = np.maximum(cnt, 1.0)
    mean = np.empty((nb, 3))
    var = np.empty((nb, 3))
    for j in range(3):
        mean[:, j] = s1[:, j] / c
        var[:, j] = s2[:, j] / c - mean[:, j] ** 2
    norm = np.sqrt((mean * mean).sum(axis=1))
    filled = cnt >= 3
    if not filled.any():
        return [], np.zeros((0, 3)), float(np.median(np.linalg.norm(acc, axis=1)))
    u = mean / np.maximum(norm, 1e-12)[:, None]
    cos = np.clip((u[1:] * u[:-1]).sum(axis=1), -1.0, 1.0)
    slow = np.degrees(np.arccos(cos)) < p.still_turn_deg
    slow_both = np.r_[True, slow] & np.r_[slow, True]
    quiet = filled & (np.sqrt(np.maximum(var, 0.0)).max(axis=1) < p.still_std_g * STANDARD_GRAVITY)
    g_ref = float(np.median(norm[quiet])) if quiet.any() else float(np.median(norm[filled]))
    still = quiet & slow_both & (np.abs(norm - g_ref) < p.still_norm_tol * g_ref)
    edges = np.diff(np.r_[0, still.astype(np.int8), 0])
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    keep = (ends - starts) >= p.still_min_bins
    spans: list[tuple[int, int]] = []
    dirs: list[np.ndarray] = []
    for a, b in zip(starts[keep], ends[keep], strict=True):
        v = (mean[a:b] * cnt[a:b, None]).sum(axis=0)
        dirs.append(v / np.linalg.norm(v))
        spans.append((_bin_start(t, a, bin_ns), _bin_start(t, b, bin_ns)))
    if spans:
        g_ref = float(np.median(norm[still]))
    return spans, np.asarray(dirs).reshape(-1, 3), g_ref


def _bin_start(t: np.ndarray, b: int, bin_ns: int) -> int:
    """The first sample of bin ``b`` or later (bins of ``bin_ns`` from ``t[0]``)."""
    return int(np.searchsorted(t, t[0] + b * bin_ns, side="left"))


def _bin_sums(
    t: np.ndarray, acc: np.ndarray, bin_ns: int, block: int = 1 << 16
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per bin of ``bin_ns`` from ``t[0]``: the sample count (float), the sums of acc (nb, 3) and of
    its squares (nb, 3). ``np.bincount`` over blocks of about ``block`` samples cut at a bin's start:
    every bin is summed in one call in sample order from 0, so the sums are those of one call over
    the whole (the same numbers), without the whole's bin index and column temporaries (8-16 B a
    sample); a spilled ``acc``'s rows leave the process's memory behind each block.
    """
    n = len(t)
    nb = int((t[-1] - t[0]) // bin_ns) + 1
    cnt = np.zeros(nb)
    s1 = np.zeros((nb, 3))
    s2 = np.zeros((nb, 3))
    lo = 0
    while lo < n:
        hi = n
        if lo + block < n:
            b = int((t[lo + block] - t[0]) // bin_ns)
            hi = _bin_start(t, b, bin_ns)
            if hi <= lo:  # one bin longer than the block: the whole bin
                hi = _bin_start(t, b + 1, bin_ns)
        idx = (t[lo:hi] - t[0]) // bin_ns
        b0 = int(idx[0])
        idx -= b0
        m = int(idx[-1]) + 1
        cnt[b0 : b0 + m] = np.bincount(idx, minlength=m)
        for j in range(3):  # column by column: no (N, 3) temporaries
            col = acc[lo:hi, j]
            s1[b0 : b0 + m, j] = np.bincount(idx, col, minlength=m)
            s2[b0 : b0 + m, j] = np.bincount(idx, col * col, minlength=m)
        release_rows(acc, lo, hi)
        lo = hi
    return cnt, s1, s2


def _turn(t_ns: np.ndarray, w: np.ndarray) -> np.ndarray:
    """The rotation (wxyz) from the first sample's frame to the last's, integrated from ``w`` (rad/s).

    The last row of :func:`omotion.calibration.consistency.gyro_orientation` (``q[k] = q[k−1] ⊗
    exp(ω[k−1]·dt[k−1])``, the same increments), as a pairwise product in order: the increments are
    multiplied two by two, ⌈log₂ n⌉ vectorised products over halving arrays (O(n) work, not the
    prefix scan's O(n log n)).
    """
    from ..calibration.consistency import gyro_increments

    q = gyro_increments(t_ns, w)
    if len(q) == 0:
        return np.array([1.0, 0.0, 0.0, 0.0])
    while len(q) > 1:
        if len(q) % 2:
            q = np.vstack([q, [1.0, 0.0, 0.0, 0.0]])
        q = quat_mul(q[0::2], q[1::2])
    return quat_normalize(q)[0]


def _residuals(
    rec: Recording, mids: np.ndarray, dirs: np.ndarray, pairs: np.ndarray, bias: np.ndarray, m: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per pair: the angle (deg) between predicted and measured gravity, and the predicted turn (deg)."""
    t = np.asarray(rec.time_ns, dtype=np.int64)
    res = np.empty(len(pairs))
    turn = np.empty(len(pairs))
    for k, i in enumerate(pairs):
        lo, hi = int(mids[i]), int(mids[i + 1]) + 1
        w = (np.asarray(rec.gyr[lo:hi], dtype=float) - bias) @ m.T
        q = _turn(t[lo:hi], w)
        pred = quat_rotate(quat_conj(q[None]), dirs[i][None])[0]
        res[k] = np.degrees(np.arccos(np.clip(pred @ dirs[i + 1], -1.0, 1.0)))
        turn[k] = np.degrees(np.arccos(np.clip(pred @ dirs[i], -1.0, 1.0)))
    return res, turn


def _candidates() -> list[tuple[str, np.ndarray]]:
    """Gyroscope mistakes a refusal can name, simplest first: °/s and rad/s confused, one axis's sign,
    two axes swapped, then their combinations (a tie goes to the simpler: a knee swing about one axis
    cannot tell the sign of x from the sign of x with y and z swapped).
    """
    out: list[tuple[str, np.ndarray]] = [
        ("the gyroscope in rad/s read as °/s (×180/π)", np.eye(3) * (180.0 / np.pi)),
        ("the gyroscope in °/s read as rad/s (×π/180)", np.eye(3) * (np.pi / 180.0)),
    ]
    axes = "xyz"
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            m = np.zeros((3, 3))
            for i, (src, s) in enumerate(zip(perm, signs, strict=True)):
                m[i, src] = s
            if np.array_equal(m, np.eye(3)):
                continue
            parts = []
            if perm != (0, 1, 2):
                parts.append("its axes in the order " + "".join(axes[i] for i in perm))
            flipped = [axes[i] for i in range(3) if signs[i] < 0]
            if flipped:
                parts.append("the sign of " + ", ".join(f"gyr_{a}" for a in flipped) + " reversed")
            out.append(("the gyroscope with " + " and ".join(parts), m))
    return sorted(out, key=lambda c: _complexity(c[1]))


def _complexity(m: np.ndarray) -> int:
    """How much a candidate changes: 0 for a unit factor, 1 per reversed axis, 2 per moved axis."""
    if np.allclose(np.abs(m), np.abs(m[0, 0]) * np.eye(3)) and m[0, 0] > 0:
        return 0
    moved = int((np.abs(np.diag(m)) == 0).sum())
    return int((m < 0).sum()) + 2 * moved


def check_sensors(rec: Recording, params: SensorCheckParams | None = None) -> SensorCheck:
    """Check gravity's norm and the gyroscope against the accelerometer (module docstring)."""
    p = params or load_params()
    if not p.enabled:
        return SensorCheck(verdict="off")
    if len(rec) < 2:
        return SensorCheck(verdict="inconclusive")
    spans, dirs, g_ref = _still_poses(rec, p)
    gravity_g = g_ref / STANDARD_GRAVITY
    if spans and not p.acc_min_g <= gravity_g <= p.acc_max_g:
        guesses = {
            "m/s² read as g": STANDARD_GRAVITY,
            "g read as m/s²": 1.0 / STANDARD_GRAVITY,
            "mg read as g": 1000.0,
            "g read as mg": 0.001,
        }
        name, _ = min(guesses.items(), key=lambda kv: abs(np.log(gravity_g / kv[1])))
        return SensorCheck(
            verdict="failed",
            gravity_g=gravity_g,
            still_poses=len(spans),
            problem=f"the accelerometer does not read gravity at rest (its unit? the values fit {name})",
            expected=f"|a| of {p.acc_min_g:g}-{p.acc_max_g:g} g at the {len(spans)} still pose(s)",
            found=f"{gravity_g:.3g} g ({g_ref:.3g} m/s²)",
        )
    base = {"gravity_g": gravity_g if spans else None, "still_poses": len(spans)}
    if len(spans) < 2:
        return SensorCheck(verdict="inconclusive", **base)
    t = np.asarray(rec.time_ns, dtype=np.int64)
    mids = np.array([(lo + hi - 1) // 2 for lo, hi in spans])
    gaps = np.diff(t[mids]) / NS_PER_S
    pairs = np.flatnonzero(gaps <= p.max_gap_s)
    if len(pairs) > p.max_pairs:
        pairs = pairs[np.linspace(0, len(pairs) - 1, p.max_pairs).round().astype(int)]
    base["pairs"] = len(pairs)
    if len(pairs) == 0:
        return SensorCheck(verdict="inconclusive", **base)
    still = np.concatenate([np.arange(lo, hi) for lo, hi in spans])
    bias = np.median(np.asarray(rec.gyr, dtype=float)[still], axis=0)
    res, turn = _residuals(rec, mids, dirs, pairs, bias, np.eye(3))
    measured = np.degrees(np.arccos(np.clip((dirs[pairs] * dirs[pairs + 1]).sum(axis=1), -1.0, 1.0)))
    informative = (measured > p.min_turn_deg) | (turn > p.min_turn_deg)
    base["informative_pairs"] = int(informative.sum())
    if informative.sum() < p.min_pairs:
        return SensorCheck(verdict="inconclusive", **base)
    med = float(np.median(res[informative]))
    base["median_residual_deg"] = med
    base["median_turn_deg"] = float(np.median(measured[informative]))
    if med <= p.max_residual_deg:
        return SensorCheck(verdict="ok", **base)
    use = pairs[informative]
    # the mistake that fits, on the shortest informative pairs (the diagnosis only, on a refusal)
    use = use[np.argsort(gaps[use])[:20]]
    best, best_res = None, np.inf
    for name, m in _candidates():
        r, _ = _residuals(rec, mids, dirs, use, bias, m)
        if float(np.median(r)) < best_res - 0.5:  # a simpler one within 0.5° wins
            best, best_res = name, float(np.median(r))
    explanation = best if best_res <= p.explain_deg else None
    # a gyroscope saturated or clipped (the ingest's finding) loses the turns beyond its range: said
    # first, as the likelier cause than a unit or an axis
    qc = getattr(rec, "qc", None)
    sat = sum(
        int(f.count)
        for f in (qc.findings if qc is not None else ())
        if f.kind == "saturation" and f.message.startswith("gyr")
    )
    return SensorCheck(
        verdict="failed",
        explanation=explanation,
        problem="the gyroscope does not turn as the accelerometer does between the still poses ("
        + (
            f"it is saturated or clipped in {sat} samples (the ingest's saturation finding): the "
            "turns beyond its range are lost; "
            if sat
            else ""
        )
        + (f"the data fit {explanation}; " if explanation else "")
        + "check gyr_unit and the axes of the export or its profile)",
        expected=f"gravity's direction predicted within {p.max_residual_deg:g}° (median of "
        f"{int(informative.sum())} pairs of still poses)",
        found=f"{med:.0f}° off, gravity having turned by {base['median_turn_deg']:.0f}°",
        **base,
    )


def require_sensors(rec: Recording, params: SensorCheckParams | None = None) -> SensorCheck:
    """:func:`check_sensors`, raising :class:`~omotion.errors.FusionError` on a failed verdict."""
    chk = check_sensors(rec, params)
    if chk.verdict == "failed":
        where = rec.info.session or "recording"
        raise FusionError(
            f"sensor check: {chk.problem}; set enabled = false in {CONFIG_NAME} of $OMOTION_CONFIG_DIR "
            "only if the sensor really moves so",
            where=where,
            expected=chk.expected,
            found=chk.found,
        )
    return chk
