"""The device clock's UTC fit (``record.clock.ClockFit``) on synthetic receive times with known truth:
the line under the lower envelope against the least-squares line it replaced (kept here as the
reference), exact lines, and the hull's invariants.
"""

from __future__ import annotations

import numpy as np
import pytest

from omotion.record.clock import CLOCK_WINDOW_S, ClockFit

PERIOD_NS = 10_000_000  # a sample every 10 ms of device time


def window_minima(device: np.ndarray, host: np.ndarray) -> np.ndarray:
    """Index of each window's soonest point (the smallest receive-minus-device time, the first of equals)."""
    w = device // int(CLOCK_WINDOW_S * 1e9)
    keep = []
    for k in np.unique(w):
        idx = np.flatnonzero(w == k)
        keep.append(idx[np.argmin(host[idx] - device[idx])])
    return np.array(keep)


def least_squares_model(device: np.ndarray, host: np.ndarray) -> tuple[float, float]:
    """The replaced fit: least squares through each window's soonest point. (slope, host at device 0)."""
    keep = window_minima(device, host)
    x = device[keep].astype(float)
    y = host[keep].astype(float)
    slope, icpt = np.polyfit(x, y, 1)
    return float(slope), float(icpt)


def loaded_receipts(seed: int, seconds: float, ppm: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(device ns, host receive ns, true send instant ns) of a device whose counter runs ``ppm`` fast,
    received on a loaded machine: a floor of 0.1 ms, exponential jitter (0.3 ms), and stalls of the
    receiving process (0.3-1.5 s, every few seconds) after which the queued samples arrive together.
    """
    rng = np.random.default_rng(seed)
    n = int(seconds * 1e9 / PERIOD_NS)
    send = 1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * PERIOD_NS  # host clock, ns
    device = np.rint(np.arange(n) * PERIOD_NS * (1 + ppm * 1e-6)).astype(np.int64)
    recv = send + 100_000 + rng.exponential(300_000, n).astype(np.int64)
    t = send[0]
    while t < send[-1]:
        t += int(rng.uniform(1.0, 4.0) * 1e9)
        end = t + int(rng.uniform(0.3, 1.5) * 1e9)
        stalled = (send >= t) & (send < end)
        recv[stalled] = np.maximum(recv[stalled], end + 50_000)
        t = end
    return device, recv, send


def fitted(device: np.ndarray, host: np.ndarray) -> ClockFit:
    fit = ClockFit()
    for d, h in zip(device.tolist(), host.tolist(), strict=True):
        fit.add(d, h)
    return fit


@pytest.mark.parametrize("seed", [1, 2, 3, 4, 5])
def test_stalls_do_not_pull_the_line_up(seed: int) -> None:
    device, recv, send = loaded_receipts(seed, 30.0, 300.0)
    model = fitted(device, recv).model()
    assert model is not None
    err_ms = (model.utc_ns(device) - send) / 1e6
    # the floor is 0.1 ms above the send instants: the line sits at it, not among the stalls
    assert np.max(np.abs(err_ms)) < 0.5, f"UTC off by up to {np.max(np.abs(err_ms)):.3f} ms"
    assert abs(model.device_clock_error_ppm - 300.0) < 20.0
    # the least-squares line through the same windows' minima is pulled up by the stalled windows
    slope, icpt = least_squares_model(device, recv)
    ls_err_ms = (icpt + slope * device.astype(float) - send) / 1e6
    assert np.max(np.abs(ls_err_ms)) > 2 * np.max(np.abs(err_ms))


def test_points_on_a_line_give_that_line() -> None:
    device = np.arange(0, 20_000) * PERIOD_NS
    host = 5_000_000_000 + device - device // 2000  # 500 ppm fast device, integer ns
    model = fitted(device, host).model()
    assert model is not None
    assert model.rms_residual_ms < 1e-6  # no cancellation: moments of receive minus device time
    assert np.max(np.abs(model.utc_ns(device) - host)) <= 1
    assert model.device_clock_error_ppm == pytest.approx(1e6 / (1 - 1 / 2000) - 1e6, abs=1e-6)


def test_the_line_lies_under_every_window_minimum_and_touches_two() -> None:
    device, recv, _ = loaded_receipts(7, 20.0, -150.0)
    fit = fitted(device, recv)
    model = fit.model()
    assert model is not None
    keep = window_minima(device, recv)
    above = recv[keep] - model.utc_ns(device[keep])
    # under every window's point and on two of them (an edge of the hull), to the model's rounding:
    # its host_ref_ns is a float64 of epoch nanoseconds (256 ns apart in 2023)
    assert (above >= -300).all()
    assert (np.abs(above) <= 300).sum() >= 2
    assert model.points == len(keep)


def test_one_window_is_slope_one_through_its_soonest_point() -> None:
    fit = ClockFit()
    fit.add(0, 1_000_000)
    fit.add(10_000_000, 10_500_000)  # received 0.5 ms after its device time: the soonest
    model = fit.model()
    assert model is not None and model.slope == 1.0 and model.points == 1
    assert int(model.utc_ns(10_000_000)) == 10_500_000
