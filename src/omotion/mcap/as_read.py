"""Estimates and fields *as read*: what :func:`~omotion.mcap.reader.read_fused` will return for an
estimate once written (the writer's encoding and the reader's decoding, in memory), so that a reduction
made at fuse time (:mod:`omotion.mcap.report_cache`) equals one made from the file, bit for bit.

Split from :mod:`omotion.mcap.reader` (which it builds on) to keep that module on reading files.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..conventions import UT_TO_T
from ..records import Calibration, Orientation
from .reader import ChannelData, _build_orientation
from .schemas import FRAME_ID, ORIENTATION_PREFIX, STATE_SUFFIX, record_dtype

#: Messages encoded and decoded at a time by :func:`orientation_as_read` (bounds its transient memory).
_AS_READ_BLOCK = 8192


def orientation_as_read(
    orientation: Orientation, calibration: Calibration | None, *, state: bool, where: str = "orientation"
) -> Orientation:
    """``orientation`` as :func:`read_fused` will return it once written with (``state=True``) or
    without its ``/state`` topic, without what a report does not read (covariance, gyro bias,
    diagnostics: None / empty): its messages encoded by the writer's own fill
    (:class:`~omotion.mcap._topics.OrientationTopic`: float32 quaternion and covariance, the state's
    precision) and decoded by this reader's (:func:`_build_orientation`), in blocks of
    :data:`_AS_READ_BLOCK` messages (the transient memory is one block's; the result is the size of
    the quaternion, angles, σ and flags).

    What a fuse-time reduction computes from it (:mod:`omotion.mcap.report_cache`) is then bit for bit
    what a report of the written file computes (the decoding is element-wise, so block by block is the
    whole file's).
    """
    from ._topics import OrientationTopic, Samples, orientation_arrays
    from .schemas import BODY, set_times, state_body, template_records

    o = orientation_arrays(orientation, calibration, where, with_state=state)
    frame_len = len(FRAME_ID) + 1
    topic = ORIENTATION_PREFIX + o.name
    meta = {"frame_id": FRAME_ID}
    # the writer's record layouts (SessionWriter._orientation_topics), decoded with the reader's
    imu_dt = record_dtype(BODY["imu"], frame_len)
    imu_w = OrientationTopic(0, imu_dt, o, state=False)
    st_w = None
    if o.with_state:
        body = state_body(o.diag.shape[1], float32=o.state_float32)
        st_w = OrientationTopic(1, record_dtype(body, frame_len), o, state=True)
    t = o.t
    out: dict[str, np.ndarray | None] = {}
    flags: dict[str, np.ndarray] = {}
    first: Orientation | None = None

    # one records buffer per topic, reused block after block (the fill writes every field the writer
    # writes; the others keep the template's constant bytes): few large allocations, so the freed
    # memory goes back to the system instead of fragmenting the heap
    buffers: dict[int, np.ndarray] = {}

    def decoded(cd: ChannelData, w: OrientationTopic, block: Samples, a: int) -> ChannelData:
        times, fill = w.messages(block)
        buf = buffers.get(w.channel_id)
        if buf is None:
            buf = buffers[w.channel_id] = template_records(_AS_READ_BLOCK, w.dtype, w.channel_id, FRAME_ID)
        r = buf[: len(times)]
        set_times(r, times, a)
        fill(r)
        cd.add(r.view(cd.dtype_for(frame_len)))
        return cd

    for a in range(0, len(t), _AS_READ_BLOCK):
        ts = t[a : a + _AS_READ_BLOCK]
        block = Samples(ts, ts, ts, None, None, None)
        imu = decoded(ChannelData(topic, "imu", {**meta, **o.imu_meta}), imu_w, block, a)
        st = None
        if st_w is not None:
            st = decoded(ChannelData(topic + STATE_SUFFIX, "state", {**meta, **o.state_meta}), st_w, block, a)
        part = _build_orientation(o.name, imu, st, where)
        if first is None:
            first = part
            for k in ("time_ns", "quat", "euler_deg", "sigma_deg"):
                v = getattr(part, k)
                out[k] = None if v is None else np.empty((len(t), *v.shape[1:]), dtype=v.dtype)
            flags = {k: np.empty(len(t), dtype=bool) for k in part.flags}
        z = a + len(ts)
        for k, arr in out.items():
            if arr is not None:
                arr[a:z] = getattr(part, k)
        for k, arr in flags.items():
            arr[a:z] = part.flags[k]
    if first is None:  # no sample: nothing is rounded
        return dataclasses.replace(orientation, cov_rad2=None, gyro_bias_rad_s=None, diagnostics={})
    return dataclasses.replace(
        first,
        time_ns=out["time_ns"],
        quat=out["quat"],
        euler_deg=out["euler_deg"],
        sigma_deg=out["sigma_deg"],
        cov_rad2=None,
        gyro_bias_rad_s=None,
        flags=flags,
        diagnostics={},
    )


def mag_as_read(mag_ut: np.ndarray | None) -> np.ndarray | None:
    """The raw field (N, 3) µT as :func:`read_session` returns it once written: through tesla and
    back, as ``/imu/mag`` stores it (NaN rows stay NaN).
    """
    if mag_ut is None:
        return None
    return (np.asarray(mag_ut, dtype=np.float64) * UT_TO_T) / UT_TO_T
