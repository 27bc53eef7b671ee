"""Throughput as a benchmark: samples/s of every filter and of peer libraries (``omotion bench speed``).

:func:`speed` times every filter on one simulated session (1 M samples by default), beside VQF's
``updateBatch``, imufusion, ``ahrs`` Madgwick and a filterpy ``KalmanFilter`` loop; slow peers are
timed on a subset and extrapolated (the row says so).

Benchmarks are tables, never assertions.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..conventions import quat_to_euler
from ..fusion.api import filter_params, prepare_inputs
from ..fusion.base import registry
from ..records import Recording
from ..simulation import simulate
from .common import filter_names


@dataclass(frozen=True)
class SpeedRow:
    """Throughput of one implementation; ``timed_samples < samples`` means extrapolated."""

    name: str
    samples: int
    timed_samples: int
    seconds: float
    samples_per_s: float
    note: str = ""


def speed_session(samples: int = 1_000_000, *, seed: int = 0, rate_hz: float = 100.0) -> Recording:
    """A simulated session of ``samples`` samples (slow rotations, typical sensor)."""
    return simulate("slow-rotation", duration_s=samples / rate_hz, sample_rate_hz=rate_hz, seed=seed)


def _time(fn, n_timed: int, n_total: int, name: str, note: str = "", repeats: int = 1) -> SpeedRow:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    dt = float(np.median(times))
    rate = n_timed / dt if dt > 0 else float("inf")
    if repeats > 1:
        note = (note + "; " if note else "") + f"median of {repeats} runs"
    if n_timed < n_total:
        note = (note + "; " if note else "") + f"timed on {n_timed} samples, extrapolated"
    return SpeedRow(
        name=name,
        samples=n_total,
        timed_samples=n_timed,
        seconds=dt * n_total / n_timed,
        samples_per_s=rate,
        note=note,
    )


def speed(
    filters: Sequence[str] | None = None,
    *,
    samples: int = 1_000_000,
    slow_subset: int = 20_000,
    seed: int = 0,
    recording: Recording | None = None,
    repeats: int = 3,
) -> list[SpeedRow]:
    """Samples/s of each filter and of the peer implementations on one session (one run).

    Whole-session implementations are timed ``repeats`` times (median) after one untimed run on the
    same data (compilation, and the first touch of fresh memory, which is slow in some virtual
    machines); the per-sample Python ones once on ``slow_subset`` samples.
    """
    rec = recording if recording is not None else speed_session(samples, seed=seed)
    n = len(rec)
    inputs = prepare_inputs(rec, None)
    sub = prepare_inputs(_head(rec, min(slow_subset, n)), None)
    rows: list[SpeedRow] = []
    slow = {"imufusion"}
    for name in filter_names(filters):
        params = filter_params(name)
        spec = registry()[name]
        if name in slow:
            spec.run(sub, params)  # warm-up
            rows.append(
                _time(
                    lambda s=spec, p=params: s.run(sub, p),
                    len(sub.time_ns),
                    n,
                    name,
                    "one Python call per sample",
                )
            )
            continue
        spec.run(sub, params)  # compile
        spec.run(inputs, params)  # warm up: the first touch of fresh memory is slow on some machines
        rows.append(_time(lambda s=spec, p=params: s.run(inputs, p), n, n, name, repeats=repeats))
    # peers, raw library calls on the same data
    try:
        import vqf

        g, a, m = (np.ascontiguousarray(x) for x in (inputs.gyr, inputs.acc, np.nan_to_num(inputs.mag)))
        vqf.VQF(1.0 / inputs.sample_rate_hz).updateBatch(g, a, m)  # warm up, as above
        rows.append(
            _time(
                lambda: vqf.VQF(1.0 / inputs.sample_rate_hz).updateBatch(g, a, m),
                n,
                n,
                "peer: vqf.VQF.updateBatch (C++)",
                repeats=repeats,
            )
        )
    except ImportError:
        pass
    try:
        from ahrs.filters import Madgwick

        k = min(slow_subset, n)
        rows.append(
            _time(
                lambda: Madgwick(
                    gyr=sub.gyr[:k],
                    acc=sub.acc[:k],
                    mag=np.nan_to_num(sub.mag[:k]),
                    frequency=inputs.sample_rate_hz,
                ),
                k,
                n,
                "peer: ahrs Madgwick",
                "pure Python",
            )
        )
    except ImportError:
        pass
    rows.append(_filterpy_loop_row(sub, n))
    return rows


def _head(rec: Recording, k: int) -> Recording:
    return dataclasses.replace(
        rec,
        time_ns=rec.time_ns[:k],
        acc=rec.acc[:k],
        gyr=rec.gyr[:k],
        mag=None if rec.mag is None else rec.mag[:k],
        truth=None,
        extra={},
    )


def _filterpy_loop_row(sub, n_total: int) -> SpeedRow:
    """One filterpy KalmanFilter (3 states, 2 measurements: the paper's model) per sample, 3 angles."""
    from filterpy.kalman import KalmanFilter

    from ..fusion.paper import process_noise

    k = len(sub.time_ns)
    z = np.stack([quat_to_euler(np.tile([1.0, 0, 0, 0], (k, 1)))[:, 0], sub.gyr[:, 0]], axis=1)

    def loop():
        kfs = [KalmanFilter(dim_x=3, dim_z=2) for _ in range(3)]
        Q = np.empty((3, 3))
        for kf in kfs:
            kf.H = np.array([[1.0, 0, 0], [0, 1.0, 1.0]])
            kf.R = np.diag([1e-4, 1e-4])
        for i in range(k):
            dt = sub.dt_s[i]
            F = np.array([[1.0, -dt, 0], [0, 1, 0], [0, 0, 1]])
            process_noise(dt, 100.0, 2.5e-7, Q)
            for kf in kfs:
                kf.predict(F=F, Q=Q)
                kf.update(z[i])

    return _time(
        loop, k, n_total, "peer: filterpy KalmanFilter loop (paper model, 3 angles)", "per-sample Python"
    )
