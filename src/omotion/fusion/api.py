"""``fuse``: run one or more orientation filters on a recording (the fusion stage's entry point).

Input handling, decided once here for every filter:

* **Calibration.** ``calibration=None`` uses the magnetometer as recorded and the gyroscope as
  recorded. Otherwise the recording goes through :func:`omotion.calibration.apply` (the one owner of
  applying a calibration): the calibration is validated (finite, well-conditioned FITTING with
  det > 0, offsets within the sensor's range, physical biases: a malformed or unusable calibration is
  a :class:`~omotion.errors.CalibrationError`), then the magnetometer, accelerometer and gyroscope
  are calibrated as ``apply`` documents. The reference field strength comes from the calibration
  (``field_ut``) and the dip angle from its metrics (``dip_deg``) when known.
* **Device check.** A calibration made on another device is refused (by ``apply``,
  :func:`omotion.calibration.validate.check_device`): when the calibration's ``device["serial"]`` and
  the recording's ``info.serial`` differ (one of them absent counts as different; both absent passes),
  a :class:`~omotion.errors.CalibrationError` says which two, unless the calibration records an
  explicit override (``omotion fuse --allow-other-device``).
* **No magnetometer** (``recording.mag is None`` or no finite row): the result is 6-D — Euler yaw is
  NaN, ``heading_available=False`` and the quaternion's heading is relative to the start. Filters that
  need a magnetometer (``FilterSpec.needs_mag``) raise a FusionError saying so.
* **NaN samples.** Magnetometer rows that are NaN are normal (a magnetometer slower than acc/gyr):
  each filter treats them as "no magnetometer sample" (documented per filter). A NaN or infinite
  accelerometer or gyroscope sample is a fault ingest should have reported: ``fuse`` raises a
  FusionError naming the first bad sample index and time rather than guessing.
* **Sensor check.** After the calibration, :func:`omotion.fusion.sensor_check.require_sensors`:
  gravity's norm at the still poses, and the gyroscope's turn between still poses against the
  accelerometer's; a unit or axis mistake (°/s read as rad/s, an axis of the wrong sign, g read as
  m/s²) is a FusionError naming what the data fit, a session it cannot judge passes.
* **Time.** ``dt_s`` comes from the timestamps (``dt_s[0]`` is the median period); timestamps must be
  strictly increasing.

Per-filter parameters come from ``configs/fusion/<filter>.toml`` (section-less keys), overridden by
``params`` (``{filter: {key: value}}`` or, for one filter, ``{key: value}``); unknown keys are errors.
"""

from __future__ import annotations

import dataclasses
import itertools
import os
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .. import _spill
from .._memory import trim
from ..config import find_config, load_toml
from ..conventions import NS_PER_S
from ..errors import FusionError, OmotionDeprecationWarning, OmotionError
from ..records import Calibration, Orientation, Recording
from .base import (
    FusionInputs,
    canonical_name,
    canonical_names,
    get_filter,
    old_names,
    params_from_dict,
    registry,
)

#: The filter ``fuse()`` and every command run when none is named: the smoother when registered, else
#: the paper's.
PREFERRED_DEFAULT_FILTERS = ("smoother", "paper")


def default_filter() -> str:
    """Name of the default filter (the first of ``PREFERRED_DEFAULT_FILTERS`` that is registered)."""
    reg = registry()
    for name in PREFERRED_DEFAULT_FILTERS:
        if name in reg:
            return name
    raise FusionError("no default filter registered", expected=" or ".join(PREFERRED_DEFAULT_FILTERS))


def _device_sample_delay_s(device: str | None) -> float | None:
    from .smoother.latency import device_sample_delay_s

    return device_sample_delay_s(device)


def prepare_inputs(
    recording: Recording, calibration: Calibration | None = None, *, block: int | None = None
) -> FusionInputs:
    """Apply the calibration and build :class:`FusionInputs` (see the module docstring).

    In blocks of ``block`` samples (default :data:`BLOCK_SAMPLES`, at least 2; the same values and
    the same errors as on the whole arrays, tests/fusion/test_prepare_blocks.py): the checks read the
    recording block by block, and the calibrated acc, gyr and mag and the periods are written block
    by block into one :class:`omotion._spill._Store` (in memory, or above ``_spill.SPILL_BYTES`` in a
    memory-mapped temporary file registered at rest: ``omotion._memory.trim`` and the filters drop its
    pages as they are done with them). A spilled recording's rows leave the process's memory behind
    each block (``_spill.release_rows``). Without a calibration the recording's acc, gyr and mag are
    the inputs' own (no copy), as before.
    """
    where = recording.info.session or "recording"
    n = len(recording)
    if n < 2:
        raise FusionError(
            "recording too short to fuse", where=where, expected="at least 2 samples", found=f"{n}"
        )
    t = np.asarray(recording.time_ns, dtype=np.int64)
    spans = _spans(n, block or BLOCK_SAMPLES)
    _check_times(t, spans, where)
    for name in ("acc", "gyr"):
        _check_finite(getattr(recording, name), name, t, spans, where)
    if not _any_nonzero(recording.acc, spans):
        # no gravity in any sample (ingest refuses such a raw export; a library-written session can
        # hold one): no filter can level on it, and the smoother would divide by |g| = 0
        raise FusionError(
            "the accelerometer reads 0 in every sample",
            where=where,
            expected="gravity (about 1 g = 9.81 m/s²) in the accelerometer: the recording "
            "of a working sensor",
            found=f"acc_x = acc_y = acc_z = 0 in all {n} samples",
        )
    field = dip = None
    calibrated, dt = _calibrated(recording, calibration, t, spans)
    if calibration is not None and calibration.mag is not None:
        field = float(calibration.mag.field_ut)
        metrics = calibration.mag.metrics
        dip_v = None if metrics is None else metrics.dip_deg
        dip = float(dip_v) if dip_v is not None else None
    # the sensors measure what their units say (gravity at rest; the gyroscope turns as gravity does)
    from .sensor_check import require_sensors

    with _spill.released_behind(calibrated.acc, calibrated.gyr):  # it reads them whole
        require_sensors(calibrated)
    gyr = np.asarray(calibrated.gyr, dtype=float)
    acc = np.asarray(calibrated.acc, dtype=float)
    mag = None if calibrated.mag is None else np.asarray(calibrated.mag, dtype=float)
    if mag is not None and not _any_finite_row(mag, spans):
        mag = None
    inputs = FusionInputs(
        time_ns=t,
        acc=np.ascontiguousarray(acc),
        gyr=np.ascontiguousarray(gyr),
        mag=mag,
        dt_s=dt,
        sample_rate_hz=float(1.0 / dt[0]),
        mag_field_ut=field,
        mag_dip_deg=dip,
        sample_delay_s=_device_sample_delay_s(recording.info.device),
    )
    for a in (inputs.acc, inputs.gyr, inputs.mag, inputs.dt_s):  # spilled: out of memory until read
        if a is not None:
            _spill.release_rows(_spill.rest(a))
    return inputs


def _spans(n: int, block: int) -> list[tuple[int, int]]:
    """Consecutive ``(lo, hi)`` of ``block`` samples (at least 2) covering ``0 .. n - 1``, none of one
    sample: a last block of one joins the one before (the calibration's ``(N, 3) @ (3, 3)`` gives
    a one-row product other last bits than the same row of a longer one: BLAS's vector path).
    """
    step = max(2, int(block))
    spans = [(lo, min(lo + step, n)) for lo in range(0, n, step)]
    if len(spans) > 1 and spans[-1][1] - spans[-1][0] == 1:
        spans[-2:] = [(spans[-2][0], n)]
    return spans


def _check_times(t: np.ndarray, spans: list[tuple[int, int]], where: str) -> None:
    """Timestamps strictly increasing (block by block; the first failure, as on the whole array)."""
    for lo, hi in spans:
        d = np.diff(t[max(lo - 1, 0) : hi])
        if (d <= 0).any():
            i = int(np.argmax(d <= 0)) + max(lo - 1, 0) + 1
            raise FusionError(
                "timestamps not strictly increasing",
                where=f"{where}, sample {i}",
                expected="time_ns[i] > time_ns[i-1]",
                found=f"{t[i - 1]} then {t[i]}",
            )


def _check_finite(a: np.ndarray, name: str, t: np.ndarray, spans: list[tuple[int, int]], where: str) -> None:
    """Every row of ``a`` (acc or gyr) finite, block by block; the error names the first bad sample
    and counts them all (as on the whole array).
    """
    first, count = -1, 0
    for lo, hi in spans:
        bad = ~np.isfinite(a[lo:hi]).all(axis=1)
        _spill.release_rows(a, lo, hi)
        if first < 0 and not bad.any():
            continue
        if first < 0:
            first = lo + int(np.argmax(bad))
        count += int(bad.sum())
    if first >= 0:
        raise FusionError(
            f"non-finite {name} sample",
            where=f"{where}, sample {first} (t = {(t[first] - t[0]) / NS_PER_S:.3f} s)",
            expected=f"finite {name} values (ingest reports NaN/inf as faults)",
            found=f"{a[first]} in {count} sample(s)",
        )


def _any_nonzero(a: np.ndarray, spans: list[tuple[int, int]]) -> bool:
    """Whether ``a`` has a non-zero value (block by block, up to the first)."""
    for lo, hi in spans:
        found = bool(np.asarray(a[lo:hi]).any())
        _spill.release_rows(a, lo, hi)
        if found:
            return True
    return False


def _any_finite_row(a: np.ndarray, spans: list[tuple[int, int]]) -> bool:
    """Whether (N, 3) ``a`` has a row of three finite values (block by block, up to the first)."""
    for lo, hi in spans:
        found = bool(np.isfinite(a[lo:hi]).all(axis=1).any())
        _spill.release_rows(a, lo, hi)
        if found:
            return True
    return False


def _calibrated(
    recording: Recording, calibration: Calibration | None, t: np.ndarray, spans: list[tuple[int, int]]
) -> tuple[Recording, np.ndarray]:
    """The recording with ``calibration`` applied (:func:`omotion.calibration.apply` block by block:
    its operations are row by row, so the blocks are the whole's values) and the sample periods
    ``dt_s`` (``dt_s[0]`` the median period), in one :class:`omotion._spill._Store`; without a
    calibration the recording itself.
    """
    n = len(t)
    f8 = np.dtype(np.float64)
    mag_rows = n if calibration is not None and recording.mag is not None else 0
    cal_rows = n if calibration is not None else 0
    store = _spill._Store(
        {"dt": ((n,), f8), "acc": ((cal_rows, 3), f8), "gyr": ((cal_rows, 3), f8), "mag": ((mag_rows, 3), f8)}
    )
    arrays = store.arrays
    dt = arrays["dt"]
    for lo, hi in spans:
        a = max(lo, 1)
        dt[a:hi] = np.diff(t[a - 1 : hi]) / NS_PER_S
    dt[0] = _spill.median(dt[1:])  # np.median's value, no whole copy
    store.release(0, n, ("dt",))
    if calibration is None:
        return recording, dt
    from ..calibration import apply

    for lo, hi in spans:
        part = dataclasses.replace(
            recording,
            time_ns=recording.time_ns[lo:hi],
            acc=recording.acc[lo:hi],
            gyr=recording.gyr[lo:hi],
            mag=None if recording.mag is None else recording.mag[lo:hi],
            truth=None,
            extra={},
        )
        out = apply(calibration, part)
        arrays["acc"][lo:hi] = out.acc
        arrays["gyr"][lo:hi] = out.gyr
        if mag_rows:
            arrays["mag"][lo:hi] = out.mag
        for name in ("acc", "gyr", "mag"):
            _spill.release_rows(getattr(recording, name), lo, hi)
        store.release(lo, hi, ("acc", "gyr", "mag"))
    mag = arrays["mag"] if mag_rows else None
    return dataclasses.replace(recording, acc=arrays["acc"], gyr=arrays["gyr"], mag=mag), dt


def filter_params(name: str, params: Mapping[str, Any] | None = None) -> Any:
    """The frozen Params of filter ``name``: ``configs/fusion/<name>.toml`` merged with ``params``."""
    name = canonical_name(name)
    spec = get_filter(name)
    values = dict(_filter_config(name))
    values.update(dict(params or {}))
    return params_from_dict(spec.params_type, values, where=f"{name} parameters")


def _filter_config(name: str) -> dict[str, Any]:
    """``fusion/<name>.toml`` of the config folder; for one release after a rename, a config folder that
    still has the file under the filter's old name is read with a deprecation warning (never ignored).
    """
    if find_config(f"fusion/{name}.toml") is None:
        for old in old_names(name):
            path = find_config(f"fusion/{old}.toml")
            if path is not None:
                warnings.warn(
                    f"{path}: the {name!r} filter's parameters are read from its old file name; "
                    f"rename it fusion/{name}.toml",
                    OmotionDeprecationWarning,
                    stacklevel=4,
                )
                return load_toml(path)
    return load_toml(f"fusion/{name}.toml")


def _params_for(name: str, params: Any, names: Sequence[str]) -> Mapping[str, Any] | None:
    if params is None:
        return None
    if dataclasses.is_dataclass(params):
        return dataclasses.asdict(params)
    if not isinstance(params, Mapping):
        raise FusionError(
            "params must be a mapping",
            expected="{filter: {key: value}} or {key: value}",
            found=type(params).__name__,
        )
    if any(isinstance(v, Mapping) for v in params.values()) or any(k in names for k in params):
        unknown = sorted(set(params) - set(names))
        if unknown:
            raise FusionError(
                "params given for filters not run: " + ", ".join(unknown),
                expected="one of " + ", ".join(names),
            )
        return params.get(name)
    if len(names) != 1:
        raise FusionError(
            "flat params are ambiguous with several filters",
            expected="{filter: {key: value}}",
            found=", ".join(sorted(params)),
        )
    return params


def run_filter(name: str, inputs: FusionInputs, params: Mapping[str, Any] | None = None) -> Orientation:
    """Run one registered filter on prepared inputs (parameters resolved as in :func:`fuse`)."""
    name = canonical_name(name)
    spec = get_filter(name)
    if spec.needs_mag and inputs.mag is None:
        raise FusionError(
            "filter needs a magnetometer",
            where=name,
            expected="a recording with magnetometer samples",
            found="none",
        )
    p = filter_params(name, params)
    return spec.run(inputs, p)


#: Samples per block of an online filter in :func:`fuse_to_file` (rounded down to the writer's chunk):
#: the paper filter's whole result is ~420 B a sample (3.6 GB at 24 h, 100 Hz); a block of 2^16
#: samples (11 min at 100 Hz) holds ~27 MB of it (2^18: ~110 MB, the peak of a 1 h run, 537 MB).
BLOCK_SAMPLES = 1 << 16


def _slice_inputs(inputs: FusionInputs, lo: int, hi: int) -> FusionInputs:
    """Samples ``lo:hi`` of ``inputs`` as their own inputs (``dt_s[0]`` the block's median period, as
    :func:`prepare_inputs` of those samples would give; an online filter measures the first period
    from the previous block's last time instead).
    """
    dt = inputs.dt_s[lo:hi].copy()
    if lo > 0 and hi > lo:
        dt[0] = float(np.median(inputs.dt_s[lo:hi]))
    return dataclasses.replace(
        inputs,
        time_ns=inputs.time_ns[lo:hi],
        acc=inputs.acc[lo:hi],
        gyr=inputs.gyr[lo:hi],
        mag=None if inputs.mag is None else inputs.mag[lo:hi],
        dt_s=dt,
    )


def runs_in_blocks(name: str) -> bool:
    """Whether :func:`run_filter_blocks` gives filter ``name`` block by block (it has an online form,
    or an output stage in blocks: ``FilterSpec.run_blocks``).
    """
    spec = get_filter(canonical_name(name))
    return spec.run_online is not None or spec.run_blocks is not None


def run_filter_blocks(
    name: str, inputs: FusionInputs, params: Mapping[str, Any] | None = None, *, block: int = BLOCK_SAMPLES
) -> Iterator[Orientation]:
    """:func:`run_filter` delivered in consecutive blocks of ``block`` samples (the last shorter).

    An online filter (``FilterSpec.run_online``) runs block by block with its state handed over,
    from the whole recording's references (``FilterSpec.block_inputs``) and its heading decision: the
    blocks joined are the whole run's result bit for bit (tests/fusion/test_blocks.py), and only one
    block's arrays are held at a time. An offline filter with ``FilterSpec.run_blocks`` (the
    smoother) runs its passes whole and gives its per-sample outputs block by block (the same
    record joined, tests/fusion/test_smoother_blocks.py). When the first block would decide the
    heading otherwise than the whole recording (no magnetometer sample in it, some later), and for
    another offline filter, the filter runs whole and its result comes as one block.
    """
    from ._common import has_heading

    name = canonical_name(name)
    spec = get_filter(name)
    n = len(inputs.time_ns)
    if spec.run_online is None and spec.run_blocks is not None and n > block >= 1:
        # an offline filter whose output stage runs in blocks (the smoother): the whole run's passes,
        # its per-sample outputs made one block at a time
        if spec.needs_mag and inputs.mag is None:
            run_filter(name, inputs, params)  # its error
        yield from spec.run_blocks(inputs, filter_params(name, params), block)
        return
    if spec.run_online is None or n <= block:
        yield run_filter(name, inputs, params)
        return
    if block < 1:
        raise FusionError("block size must be positive", where=name, expected="block >= 1", found=str(block))
    first = _slice_inputs(inputs, 0, block)
    if has_heading(first) != has_heading(inputs):
        yield run_filter(name, inputs, params)
        return
    if spec.needs_mag and inputs.mag is None:
        run_filter(name, inputs, params)  # its error
    p = filter_params(name, params)
    ref = spec.block_inputs(inputs) if spec.block_inputs is not None else inputs
    state = None
    for lo in range(0, n, block):
        o, state = spec.run_online(_slice_inputs(ref, lo, min(lo + block, n)), p, state)
        yield o
        _spill.done_with_rows(ref, lo, lo + block, first=lo == 0)  # a spilled recording: out of memory


def fuse(
    recording: Recording,
    calibration: Calibration | None = None,
    filter: str | Sequence[str] | None = None,
    params: Mapping[str, Any] | None = None,
) -> Orientation | dict[str, Orientation]:
    """Orientation of every sample of ``recording`` by one filter (or a dict of several).

    Parameters
    ----------
    recording : the session (SI, sensor frame).
    calibration : applied as described in the module docstring; None uses the data as recorded.
    filter : a registered filter name (``omotion.fusion.base.registry()``), or a list of names; None
        (the default) runs :func:`default_filter`, as the commands do. A deprecated name (``omotion``
        for ``paper``) is accepted with a DeprecationWarning.
    params : parameter overrides, ``{key: value}`` for one filter or ``{filter: {key: value}}``.

    Returns
    -------
    Orientation (N samples in, N out), or ``dict[name, Orientation]`` when ``filter`` is a list (keyed by
    the registered names).
    """
    if filter is None:
        filter = default_filter()
    inputs = prepare_inputs(recording, calibration)
    if isinstance(filter, str):
        filter = canonical_name(filter)
        return run_filter(filter, inputs, _params_for(filter, params, [filter]))
    names = canonical_names(filter)
    if isinstance(params, Mapping):  # {old_name: {...}} keyed as the names run
        params = {canonical_name(k) if isinstance(v, Mapping) else k: v for k, v in params.items()}
    if not names:
        raise FusionError("no filter named", expected="at least one filter name")
    return {n: run_filter(n, inputs, _params_for(n, params, names)) for n in names}


@dataclass(frozen=True)
class FusedFile:
    """What :func:`fuse_to_file` wrote.

    ``path``: the fused MCAP; ``orientations``: filter → its :class:`~omotion.records.Orientation`
    without ``cov_rad2``, ``gyro_bias_rad_s`` and ``diagnostics`` (written to the file, not kept:
    what a report uses is quaternion, Euler angles, σ and flags), and for a filter after the first
    without its flags (the report's flags are the main filter's) and, when the recording has no
    truth, without its σ (used only by Table I against truth): 29 B a sample less each; empty when
    asked not to keep them (``keep_estimates=False``); ``failed``: filter → the error of a filter
    after the first that could not run (only with ``keep_going``); ``heading_available``: filter →
    whether its estimate has a heading (a magnetometer was used), kept also without the estimates.
    """

    path: Path
    orientations: dict[str, Orientation]
    failed: dict[str, OmotionError]
    heading_available: dict[str, bool] = dataclasses.field(default_factory=dict)


def fuse_to_file(
    recording: Recording,
    path: str | os.PathLike[str],
    *,
    calibration: Calibration | None = None,
    filters: Sequence[str] | None = None,
    params: Mapping[str, Any] | None = None,
    source_session: str | os.PathLike[str] | None = None,
    full_state: bool = False,
    provenance: Mapping[str, Any] | None = None,
    overwrite: bool = False,
    keep_going: bool = False,
    on_main: Callable[[Orientation], Callable[[Any], None] | None] | None = None,
    keep_estimates: bool = True,
) -> FusedFile:
    """Run ``filters`` on ``recording`` and write the fused MCAP, one filter at a time.

    With ``source_session`` (the ``session.mcap`` ``recording`` was read from) the file references its
    raw topics (:mod:`omotion.mcap.source`) and each filter is written as soon as it has run, then
    freed but for what a report uses: the peak holds one filter's full result, not all of them. Without
    it the file is self-contained (raw topics copied), written once every filter has run.

    Parameters
    ----------
    filters : names, the first the main one (default: :func:`default_filter`).
    params : as for :func:`fuse` (``{filter: {key: value}}``, or flat for one filter).
    full_state : write every filter's ``/state`` topic (default: the main filter's only).
    provenance : ``omotion.provenance`` (see :func:`omotion.mcap.provenance`).
    keep_going : a filter after the first that raises an :class:`~omotion.errors.OmotionError` is
        left out and reported in ``failed`` (``omotion run``'s reference filters); otherwise it raises.
    on_main : called with the main filter's whole estimate as soon as it has run (before it is
        slimmed); what it returns, if not None, is called with the open
        :class:`~omotion.mcap.SessionWriter` once every filter is written, before the file closes
        (more topics derived from the main estimate, e.g. ``--location``'s segment angles).
    keep_estimates : return every filter's slim record in ``FusedFile.orientations`` (the default).
        False (``omotion run``, whose report comes from the file's report data): by reference, no
        filter's record is kept past the report data's use of it — the fuse-time report data
        (:class:`omotion.mcap.report_cache.ReportData`) takes each filter right after its write and
        keeps of the main one its quaternion and angles only, held in float32 where the file's
        values are float32 (the same numbers): at most the main filter's and one other's records
        are held, not every filter's (~1.7 GB at 24 h, 100 Hz, the default three filters).
    """
    from ..mcap import SessionWriter, write_session
    from ..mcap.as_read import orientation_as_read
    from ..mcap.report_cache import ReportData, add_report_cache

    names = canonical_names(filters) if filters else [default_filter()]
    if not names:
        raise FusionError("no filter named", expected="at least one filter name")
    if isinstance(params, Mapping):
        params = {canonical_name(k) if isinstance(v, Mapping) else k: v for k, v in params.items()}
    kept: dict[str, Orientation] = {}
    heading: dict[str, bool] = {}
    failed: dict[str, OmotionError] = {}

    prepared: list[FusionInputs] = []

    def inputs() -> FusionInputs:
        """The filters' inputs, prepared once for every filter of the run (the first filter's
        errors are the run's: every filter would raise the same).
        """
        if not prepared:
            prepared.append(prepare_inputs(recording, calibration))
        return prepared[0]

    def run(i: int, name: str) -> Orientation | None:
        try:
            return run_filter(name, inputs(), _params_for(name, params, names))
        except OmotionError as exc:
            if i == 0 or not keep_going:
                raise
            failed[name] = exc
            return None

    def _blocks_into(w: Any, i: int, name: str, state: bool) -> Orientation | None:
        """Filter ``name`` run in blocks into ``w``; its slim record (or None: failed, keep_going).
        Whatever fails before the first block is written follows ``keep_going``; a failure after it
        (part of the filter in the file) is raised.
        """
        block = _block_for(w)
        gathered = _gather(i)
        try:
            blocks = run_filter_blocks(name, inputs(), _params_for(name, params, names), block=block)
            first = next(blocks)
        except OmotionError as exc:
            if i == 0 or not keep_going:
                raise
            failed[name] = exc
            return None

        w.add_orientation_blocks(gathering(itertools.chain([first], blocks), gathered, state), state=state)
        return gathered.result()

    def gathering(blocks: Iterator[Orientation], g: _Gather, state: bool) -> Iterator[Orientation]:
        """``blocks`` passed on to the writer, each added to ``g`` as the file will hold it
        (element-wise: the blocks' as read = the whole's).
        """
        for o in blocks:
            g.add(as_read(o, state))
            yield o

    def as_read(o: Orientation, state: bool) -> Orientation:
        return orientation_as_read(o, calibration, state=state, where=str(path))

    def _gather(i: int) -> _Gather:
        """The slim record of filter ``i`` gathered as written (in float32 where the file's values are
        float32, unless the records are returned).
        """
        n = len(recording.time_ns)
        return _Gather(
            n,
            *_kept_parts(i),
            time_ns=recording.time_ns,
            float32=not keep_estimates,
            spill=not keep_estimates,
        )

    def _kept_parts(i: int) -> tuple[bool, bool]:
        """(flags, σ) kept of filter ``i`` for the report: the main filter's both; another's flags
        never (the report's flags are the main filter's), its σ only with truth (Table I's ±2σ).
        """
        return (True, True) if i == 0 else (False, recording.truth is not None)

    after: list[Callable[[Any], None]] = []

    def main_done(o: Orientation) -> None:
        step = on_main(o) if on_main is not None else None
        if step is not None:
            after.append(step)

    if source_session is None:
        results = {n: o for i, n in enumerate(names) if (o := run(i, n)) is not None}
        main_done(results[names[0]])
        out = write_session(
            recording,
            path,
            calibration=calibration,
            orientations=list(results.values()),
            provenance=provenance,
            overwrite=overwrite,
            full_state=full_state,
            before_close=lambda w: [step(w) for step in after],
        )
        slim = {n: _slim(o, *_kept_parts(i)) for i, (n, o) in enumerate(results.items())}
        return FusedFile(out, slim, failed, {n: o.heading_available for n, o in results.items()})
    # the time base is enough; read-only, the writer keeps it by reference (not a copy: 8 B a sample
    # for the whole fusion, 69 MB at 24 h): this function changes no value of the recording
    base = np.asarray(recording.time_ns).view()
    base.flags.writeable = False
    times = dataclasses.replace(recording, time_ns=base, mag=None, truth=None, extra={})
    with SessionWriter(
        path,
        recording.info,
        calibration=calibration,
        provenance=provenance,
        overwrite=overwrite,
        with_mag=False,
        source_session=source_session,
    ) as w:
        w.set_qc(recording.qc)
        w.append(times, last=True)
        # the report data (omotion.mcap.report_cache) takes each filter as soon as it is written
        report = ReportData(recording, calibration)

        def done(name: str, slim: Orientation) -> None:
            trim()  # what the filter's run freed, before its part of the report data (~150 MB at 24 h)
            report.add(name, slim)
            heading[name] = bool(slim.heading_available)
            if keep_estimates:
                kept[name] = slim

        for i, name in enumerate(names):
            trim()  # what the previous stage freed back to the OS before this filter's arrays
            state = full_state or i == 0
            if runs_in_blocks(name) and not (i == 0 and on_main is not None):
                # an online filter block by block into the writer: one block's full result held at a time
                slim = _blocks_into(w, i, name, state)
                if slim is not None:
                    done(name, slim)
                del slim
                continue
            o = run(i, name)
            if o is not None:
                if i == 0:
                    main_done(o)
                # written in views of blocks: the writer's layout (float32 state, xyzw quaternions,
                # packed flags) is made one block at a time, not for the whole estimate at once; kept
                # as the file holds it (float32 quaternion, the state's precision): the report data
                # below and the caller's report then have the numbers a report of the file has
                # the slim record gathered block by block as written (a whole as_read held its
                # ~150 B a sample beside the estimate: +1.3 GB at 24 h)
                gathered = _gather(i)
                views = _block_views(o, _block_for(w))
                w.add_orientation_blocks(gathering(views, gathered, state), state=state)
                del o, views  # written: only the slim record stays
                done(name, gathered.result())
                del gathered
        add_report_cache(w, report, source_session, path)  # omotion.mcap.report_cache
        for step in after:
            step(w)
    return FusedFile(w.path, kept, failed, heading)


def _block_for(w: Any) -> int:
    """:data:`BLOCK_SAMPLES` rounded down to a multiple of the writer's orientation chunk (at least one)."""
    return max(w.orientation_block, BLOCK_SAMPLES // w.orientation_block * w.orientation_block)


def _block_views(o: Orientation, block: int) -> Iterator[Orientation]:
    """``o`` as consecutive blocks of ``block`` samples (views of its arrays, no copy)."""
    n = len(o.time_ns)

    def part(a: Any, lo: int, hi: int) -> Any:
        return None if a is None else a[lo:hi]

    for lo in range(0, max(n, 1), block):
        hi = min(n, lo + block)
        yield dataclasses.replace(
            o,
            **{k: part(getattr(o, k), lo, hi) for k in ("time_ns", "quat", "euler_deg", "sigma_deg",
                                                         "cov_rad2", "gyro_bias_rad_s")},
            flags={k: v[lo:hi] for k, v in o.flags.items()},
            diagnostics={k: v[lo:hi] for k, v in o.diagnostics.items()},
        )  # fmt: skip


class _Gather:
    """The slim record (:func:`_slim`) of an estimate given in blocks, filled in place (no copy of the
    parts joined at the end). With ``time_ns`` (the recording's, (N,) int64), the record's times
    are that array itself while every block's times equal it (as they do: the file's log times are
    the samples'), not a copy per filter (8 B a sample each). With ``float32``, a float64 part whose
    values are float32 values bit for bit (what the file holds: a quaternion as read, the main
    filter's angles and σ) is kept in float32 (half the bytes, the same numbers once converted back);
    a block that is not (angles derived in float64) turns that part into float64 from there on.

    With ``spill`` the parts live in an :class:`omotion._spill._Store` (a memory-mapped temporary
    file above :data:`omotion._spill.SPILL_BYTES`: the main filter's record is 43 B a sample, 371 MB
    at 24 h, 100 Hz): each block's rows leave the process's memory as soon as they are copied in,
    and the parts are registered at rest (:func:`omotion._spill.rest`), so that the report data's
    reads (block by block, :func:`omotion._spill.column`) and every ``trim()`` release them again;
    the same values as in memory.
    """

    def __init__(
        self,
        n: int,
        flags: bool = True,
        sigma: bool = True,
        time_ns: np.ndarray | None = None,
        float32: bool = False,
        spill: bool = False,
    ) -> None:
        self.n, self.pos = n, 0
        self.keep = (flags, sigma)
        self.float32 = float32
        self.spill = spill
        self.first: Orientation | None = None
        self.arrays: dict[str, np.ndarray | None] = {}
        self.flags: dict[str, np.ndarray] = {}
        self.stores: dict[str, _spill._Store] = {}
        self.time_ns = time_ns if time_ns is not None and len(time_ns) == n else None

    def _empty(self, name: str, shape: tuple[int, ...], dtype: Any) -> np.ndarray:
        """An (uninitialised) part: in memory, or in a store of its own with ``spill``."""
        if not self.spill:
            return np.empty(shape, dtype)
        store = _spill._Store({name: (shape, np.dtype(dtype))})
        self.stores[name] = store
        return _spill.rest(store.arrays[name])

    def add(self, o: Orientation) -> None:
        m = len(o.time_ns)
        if self.first is None:
            self.first = o
            for k in ("time_ns", "quat", "euler_deg", "sigma_deg")[: 4 if self.keep[1] else 3]:
                a = getattr(o, k)
                a = None if a is None else np.asarray(a)
                if (
                    k == "time_ns"
                    and self.time_ns is not None
                    and a is not None
                    and a.dtype == self.time_ns.dtype
                ):
                    continue  # shared while equal (below)
                dtype = None if a is None else a.dtype
                if dtype == np.float64 and self.float32 and _float32_exact(a):
                    dtype = np.dtype(np.float32)
                self.arrays[k] = None if a is None else self._empty(k, (self.n, *a.shape[1:]), dtype)
            if self.keep[0]:
                self.flags = {
                    k: self._empty(f"flag/{k}", (self.n,), np.asarray(v).dtype) for k, v in o.flags.items()
                }
        if "time_ns" not in self.arrays and not np.array_equal(
            o.time_ns, self.time_ns[self.pos : self.pos + m]
        ):
            # times other than the recording's: a copy of its own from here on
            own = self._empty("time_ns", (self.n,), self.time_ns.dtype)
            own[: self.pos] = self.time_ns[: self.pos]
            self.arrays["time_ns"] = own
        for k, dst in self.arrays.items():
            if dst is None:
                continue
            part = getattr(o, k)
            if dst.dtype == np.float32 and not _float32_exact(part):
                # not float32 values: float64 from here on
                wide = self._empty(k, dst.shape, np.float64)
                wide[: self.pos] = dst[: self.pos]
                self.arrays[k] = dst = wide
                if k in self.stores:
                    self.stores[k].release(0, self.pos)
            dst[self.pos : self.pos + m] = part
        for k, dst in self.flags.items():
            dst[self.pos : self.pos + m] = o.flags[k]
        for store in self.stores.values():
            store.release(self.pos, self.pos + m)  # copied in: out of memory (spilled stores only)
        self.pos += m

    def result(self) -> Orientation:
        assert self.first is not None and self.pos == self.n
        arrays = dict(self.arrays)
        if "time_ns" not in arrays:
            arrays["time_ns"] = self.time_ns
        return dataclasses.replace(_slim(self.first, *self.keep), **arrays, flags=dict(self.flags))


def _float32_exact(a: np.ndarray) -> bool:
    """Whether float64 ``a`` holds float32 values only, bit for bit (NaNs included)."""
    a = np.ascontiguousarray(a, dtype=np.float64)
    return bool(np.array_equal(a.astype(np.float32).astype(np.float64).view(np.uint64), a.view(np.uint64)))


def _slim(o: Orientation, flags: bool = True, sigma: bool = True) -> Orientation:
    """``o`` without the arrays a report does not use (covariance, gyro bias, diagnostics; the flags
    and the σ unless asked for).
    """
    return dataclasses.replace(
        o,
        cov_rad2=None,
        gyro_bias_rad_s=None,
        diagnostics={},
        flags=o.flags if flags else {},
        sigma_deg=o.sigma_deg if sigma else None,
    )
