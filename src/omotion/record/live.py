"""The live view: a Foxglove WebSocket server (``foxglove-sdk``) fed from the recording.

Topics (JSON encoding, JSON schemas): ``/imu/data_raw`` (acceleration m/s², angular velocity
rad/s), ``/imu/mag`` (magnetic field, T) and ``/orientation/<filter>`` (quaternion sensor → ENU, x y z
w, and roll/pitch/yaw in degrees) from an online filter of :mod:`omotion.fusion` (Madgwick by
default; any filter with ``run_online``).

The live path never blocks the file path: :meth:`LiveView.submit` puts a block into a bounded queue
and drops it when the queue is full (counted in ``dropped``); a worker thread runs the filter and
logs the messages; the SDK's server drops the oldest messages for a slow viewer.
"""

from __future__ import annotations

import logging
import queue
import threading
from typing import Any

import numpy as np

from ..conventions import NS_PER_S, UT_TO_T
from ..errors import ConfigError
from ..records import Recording

__all__ = ["LiveView", "parse_live", "TOPICS"]

log = logging.getLogger(__name__)

TOPICS = ("/imu/data_raw", "/imu/mag")
#: Most messages per second per topic sent to viewers (the rest of a block is skipped).
MAX_MESSAGE_RATE_HZ = 100.0

_VEC3 = {"type": "object", "properties": {a: {"type": "number"} for a in "xyz"}}
_STAMP = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
_IMU_SCHEMA = {
    "type": "object",
    "title": "omotion.ImuRaw",
    "properties": {
        "timestamp": _STAMP,
        "frame_id": {"type": "string"},
        "linear_acceleration": _VEC3,
        "angular_velocity": _VEC3,
    },
}
_MAG_SCHEMA = {
    "type": "object",
    "title": "omotion.MagneticField",
    "properties": {"timestamp": _STAMP, "frame_id": {"type": "string"}, "magnetic_field": _VEC3},
}
_ORI_SCHEMA = {
    "type": "object",
    "title": "omotion.Orientation",
    "properties": {
        "timestamp": _STAMP,
        "frame_id": {"type": "string"},
        "orientation": {"type": "object", "properties": {a: {"type": "number"} for a in "xyzw"}},
        "roll_deg": {"type": "number"},
        "pitch_deg": {"type": "number"},
        "yaw_deg": {"type": ["number", "null"]},
    },
}


def parse_live(text: str) -> tuple[str, int]:
    """``[HOST:]PORT`` → (host, port); host defaults to 127.0.0.1."""
    host, sep, port = text.rpartition(":")
    if not port.isdigit() or not 0 <= int(port) < 65536:
        raise ConfigError("invalid --live", expected="[HOST:]PORT", found=repr(text))
    return (host.strip("[]") or "127.0.0.1") if sep else "127.0.0.1", int(port)


def _stamp(t: int) -> dict[str, int]:
    sec, nsec = divmod(int(t), NS_PER_S)
    return {"sec": int(sec), "nsec": int(nsec)}


def _vec(v: np.ndarray) -> dict[str, float]:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


class LiveView:
    """A Foxglove WebSocket server on ``host:port`` (0: a free port, see :attr:`port`)."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 8765,
        *,
        filter_name: str = "madgwick",
        queue_blocks: int = 32,
    ) -> None:
        try:
            import foxglove
        except ImportError as exc:  # pragma: no cover - a dependency; the hint says what to install
            raise ConfigError(
                "the live view needs the foxglove-sdk package",
                expected="pip install foxglove-sdk",
                found=str(exc),
            ) from exc
        from ..fusion.base import get_filter

        self.spec = get_filter(filter_name)
        if self.spec.run_online is None:
            raise ConfigError(
                "filter has no online form",
                where="--filter",
                expected="madgwick, mahony, ...",
                found=filter_name,
            )
        from ..fusion.api import filter_params

        self.params = filter_params(filter_name)
        self.filter_name = filter_name
        self.server = foxglove.start_server(name="omotion record", host=host, port=port)
        self.port = self.server.port
        self.host = host
        self._imu = foxglove.Channel("/imu/data_raw", schema=_IMU_SCHEMA)
        self._mag = foxglove.Channel("/imu/mag", schema=_MAG_SCHEMA)
        self._ori = foxglove.Channel(f"/orientation/{filter_name}", schema=_ORI_SCHEMA)
        self.topics = (*TOPICS, f"/orientation/{filter_name}")
        self._q: queue.Queue[Recording | None] = queue.Queue(maxsize=queue_blocks)
        self.dropped = 0  # samples the viewer did not get (queue full)
        self.published = 0
        self._state: Any = None
        self._pending: Recording | None = None
        self._last_sent = -(1 << 62)
        # the filter's kernels may need a JIT compile (tens of seconds on a busy machine, once: numba
        # caches it): done on its own thread; until then the raw topics flow without orientation
        self._filter_ready = threading.Event()
        threading.Thread(target=self._warm_up, name="omotion-live-jit", daemon=True).start()
        self._thread = threading.Thread(target=self._work, name="omotion-live", daemon=True)
        self._thread.start()

    def _warm_up(self) -> None:
        from ..fusion.api import prepare_inputs
        from ..records import SessionInfo

        n = 4
        t = np.arange(n, dtype=np.int64) * 10_000_000
        b = Recording(
            t,
            np.tile([0.0, 0.0, 9.81], (n, 1)),
            np.zeros((n, 3)),
            np.tile([20.0, 0.0, -40.0], (n, 1)),
            SessionInfo("warm-up"),
        )
        try:
            self.spec.run_online(prepare_inputs(b), self.params, None)
        except Exception:  # noqa: BLE001 - then the first real block reports it
            log.exception("live view: filter warm-up failed")
        self._filter_ready.set()

    def submit(self, block: Recording) -> None:
        """Hand a block to the viewer; never blocks (a full queue drops the block)."""
        try:
            self._q.put_nowait(block)
        except queue.Full:
            self.dropped += len(block)

    def _work(self) -> None:
        while True:
            block = self._q.get()
            if block is None:
                return
            try:
                self._publish(block)
            except Exception:  # noqa: BLE001 - the viewer must never take the recorder down
                log.exception("live view: block skipped")

    def _publish(self, block: Recording) -> None:
        from ..fusion.api import prepare_inputs

        if self._pending is not None:  # a one-sample block waits for the next
            p = self._pending
            block = Recording(
                np.concatenate([p.time_ns, block.time_ns]),
                np.concatenate([p.acc, block.acc]),
                np.concatenate([p.gyr, block.gyr]),
                None if block.mag is None or p.mag is None else np.concatenate([p.mag, block.mag]),
                block.info,
            )
            self._pending = None
        if len(block) < 2 and self._state is None:
            self._pending = block
            return
        ori = None
        if self._filter_ready.is_set():
            ori, self._state = self.spec.run_online(prepare_inputs(block), self.params, self._state)
        min_step = NS_PER_S / MAX_MESSAGE_RATE_HZ
        for i in range(len(block)):
            t = int(block.time_ns[i])
            if t - self._last_sent < min_step:
                continue
            self._last_sent = t
            stamp = _stamp(t)
            self._imu.log(
                {
                    "timestamp": stamp,
                    "frame_id": "imu",
                    "linear_acceleration": _vec(block.acc[i]),
                    "angular_velocity": _vec(block.gyr[i]),
                },
                log_time=t,
            )
            if block.mag is not None and np.isfinite(block.mag[i]).all():
                self._mag.log(
                    {"timestamp": stamp, "frame_id": "imu", "magnetic_field": _vec(block.mag[i] * UT_TO_T)},
                    log_time=t,
                )
            self.published += 1
            if ori is None:
                continue
            w, x, y, z = (float(v) for v in ori.quat[i])
            r, p, yaw = (float(v) for v in ori.euler_deg[i])
            self._ori.log(
                {
                    "timestamp": stamp,
                    "frame_id": "imu",
                    "orientation": {"x": x, "y": y, "z": z, "w": w},
                    "roll_deg": r,
                    "pitch_deg": p,
                    "yaw_deg": None if np.isnan(yaw) else yaw,
                },
                log_time=t,
            )

    def close(self, timeout_s: float = 5.0) -> None:
        try:
            self._q.put(None, timeout=timeout_s)
        except queue.Full:
            pass
        self._thread.join(timeout_s)
        self.server.stop()
