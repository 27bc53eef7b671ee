"""Records → topics: :class:`SessionWriter` (streaming, block by block) and :func:`write_session`
(one whole recording, a thin call of the writer).

How the file becomes visible
----------------------------
The writer writes ``<name>.mcap.partial`` beside the output and renames it to ``<name>.mcap``
when :meth:`SessionWriter.close` has written the summary (fsync before and after the rename), so a
file under the final name is always complete. Inside :func:`omotion._io.deferred_sync` (each
session of ``omotion run`` and ``omotion batch``) the fsyncs come after the rename, on a background
thread, while the session goes on: the file under its final name is complete for every reader and
after any process kill (its bytes are all in the page cache before the rename), and durable against
a power cut once the session's ``run.json`` says so (written after the syncs; a rerun trusts nothing
else, and checks every output's sha256 besides). Until then the partial file is a valid MCAP prefix:
after :meth:`SessionWriter.flush` every sample appended so far is on disk in complete chunks, and
``omotion recover <name>.mcap.partial -o <name>.mcap`` salvages them if the writer dies (SIGKILL,
power loss). An exception inside the ``with`` block removes the partial file when nothing was
flushed (nothing was promised); after a flush it is kept for ``recover``. A partial file already
there (a writer that died) is never clobbered silently: the writer refuses to start unless
``overwrite`` is given, and the message says how to recover it.

Where metadata goes
-------------------
The header, schemas, channels, ``omotion.session``, ``omotion.calibration`` (with the
``calibration.json`` attachment, log time = the first sample's) and ``omotion.provenance`` are
written at the first :meth:`~SessionWriter.append` (or :meth:`~SessionWriter.flush`), before any
chunk, so a cut file keeps them. ``omotion.qc`` goes there too when :meth:`SessionWriter.set_qc`
was called before that, and ``omotion.truth`` (it holds the movement intervals of the whole
recording) when that first append was also the last (``last=True``): this is what
:func:`write_session` does, which therefore writes the same bytes as the whole-recording writer
before it. Otherwise they are written after the last chunk, at :meth:`SessionWriter.close`;
readers take the last record of a name.

With ``defer_metadata=True`` (the streamed ``omotion ingest``, whose session info and QC are known
only at the end of the raw file) the chunks go to a temporary spool and every record before the data
is written at :meth:`~SessionWriter.close`, with the last :meth:`~SessionWriter.set_info`,
:meth:`~SessionWriter.set_qc` and :meth:`~SessionWriter.set_extra_columns` in the places
:func:`write_session` gives them: the same bytes as :func:`write_session` of the whole recording. Such
a writer cannot :meth:`~SessionWriter.flush` (nothing is recoverable before it is closed).

Length (~1,110 lines, kept whole for now; the thread of ``append(wait=False)`` is in :mod:`._emit`):
most of it is the one :class:`SessionWriter`, whose raw append, orientation topics, deferred metadata
and summary share its open state (chunk writer, channel ids, time base, spool); the candidates to move
out are the orientation-topic methods (``add_orientation``, ``add_orientation_blocks``) over a small
writer protocol — not done yet.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from .._io import current_deferred_sync, fsync_folder
from ..config import config_hashes
from ..conventions import NS_PER_S, UT_TO_T
from ..errors import McapFormatError, OutputExistsError
from ..records import Calibration, Orientation, QCReport, Recording, SessionInfo
from ..spans import mask_to_intervals
from ._emit import Emitter
from ._topics import (
    ExtraColumn,
    ExtraTopic,
    ImuRawTopic,
    MagTopic,
    OrientationArrays,
    OrientationTopic,
    Samples,
    Topic,
    TruthTopic,
    declared_columns,
    extra_columns,
    orientation_arrays,
    require_shape,
    sensor_attachment_name,
    sensor_meta_name,
    sensor_topic,
)
from .schemas import (
    BODY,
    CALIBRATION_ATTACHMENT,
    FRAME_ID,
    IMU_SCHEMA,
    LIBRARY,
    MAG_SCHEMA,
    META_CALIBRATION,
    META_PROVENANCE,
    META_QC,
    META_SESSION,
    META_SOURCE,
    META_TRUTH,
    ORIENTATION_PREFIX,
    QUAT_STAMPED_SCHEMA,
    STATE32_SCHEMA,
    STATE_SCHEMA,
    STATE_SUFFIX,
    TOPIC_EXTRA,
    TOPIC_IMU,
    TOPIC_MAG,
    TOPIC_MAG_CAL,
    TOPIC_TRUTH,
    dumps,
    encode_meta,
    extra_body,
    extra_schema,
    record_dtype,
    set_times,
    state_body,
    template_records,
)
from .source import SourceSession, source_session
from .writer import McapWriter

#: Metadata names the session writer writes itself (refused in :meth:`SessionWriter.add_metadata`).
_OWN_METADATA = frozenset({META_SESSION, META_QC, META_CALIBRATION, META_PROVENANCE, META_TRUTH, META_SOURCE})

__all__ = [
    "SessionWriter",
    "ExtraColumn",
    "write_session",
    "provenance",
    "command_line",
    "output_path",
    "PARTIAL_SUFFIX",
    "CHUNK_TARGET_BYTES",
]

#: Uncompressed bytes aimed at per chunk (the largest channel of a block of samples).
CHUNK_TARGET_BYTES = 1 << 20

#: zstd level of the chunks of a fused file (orientations, by reference). Its records are float32-rounded
#: estimates, where a real level pays. 2-min 3-filter session by reference (12,000 samples, 1.21 MB raw
#: export): level -3 (the session files' :data:`~omotion.mcap.writer.ZSTD_LEVEL`) 3.79 MB, 0.14 s CPU;
#: -1 3.51 MB; 1 3.38 MB, 0.17 s; 3 3.30 MB, 0.23 s. 1 h: level 1 99.5 MB (2.69x the raw export), 2.9 s
#: CPU; 3 96.6 MB, 5.2 s; 5 97.2 MB, 9.4 s (docs/decisions.md, "Compact fused files by reference").
FUSED_ZSTD_LEVEL = 1

#: Suffix of the file a writer writes until it is closed.
PARTIAL_SUFFIX = ".partial"


# ------------------------------------------------------------------------------------------------
# Provenance (built by the callers: the writer never reads the command line)
# ------------------------------------------------------------------------------------------------


def command_line(argv: Sequence[str]) -> str:
    """The command as provenance records it: program name without its folder, then the arguments
    (``omotion ingest raw/s.txt -o sessions``); ``""`` for an empty ``argv``.
    """
    return " ".join([Path(argv[0]).name, *argv[1:]]) if argv else ""


def provenance(fields: Mapping[str, Any] | None = None, *, argv: Sequence[str] = ()) -> dict[str, Any]:
    """The provenance omotion's commands write: ``command`` (from ``argv``, e.g. ``sys.argv``, as
    the caller gives it), ``config_hashes`` (sha256 of every config file in use), then ``fields``
    (whose keys win). The writer puts ``omotion_version`` and ``library`` before it.
    """
    out: dict[str, Any] = {"command": command_line(argv), "config_hashes": config_hashes()}
    out.update(fields or {})
    return out


# ------------------------------------------------------------------------------------------------
# Checks and encodings
# ------------------------------------------------------------------------------------------------


def output_path(path: str | os.PathLike[str], *, fused: bool) -> Path:
    """``path`` itself for a ``*.mcap`` name, else ``path / "session.mcap"`` (``fused.mcap``)."""
    p = Path(path)
    if p.is_dir() or p.suffix.lower() != ".mcap":
        return p / ("fused.mcap" if fused else "session.mcap")
    return p


#: Samples per piece of :func:`check_times`' step check (8 MB of steps).
_CHECK_PIECE = 1 << 20


def check_times(time_ns: Any, where: str) -> np.ndarray:
    t = np.asarray(time_ns)
    if t.ndim != 1 or not np.issubdtype(t.dtype, np.integer):
        raise McapFormatError(
            "time_ns must be a 1-D integer array",
            where=where,
            expected="(N,) int64 ns",
            found=f"{t.dtype} shape {t.shape}",
        )
    t = t.astype(np.int64, copy=False)
    if len(t):
        if t[0] < 0:
            raise McapFormatError(
                "sample times must be UTC epoch ns ≥ 0 (MCAP log_time is unsigned)",
                where=f"{where} sample 0",
                found=str(int(t[0])),
            )
        if t[-1] >= (2**31) * NS_PER_S:
            raise McapFormatError(
                "sample time beyond the int32 seconds of a ROS 2 header stamp",
                where=where,
                found=str(int(t[-1])),
            )
        # the steps a piece at a time (a day's whole steps and their mask were 78 MB)
        for a in range(0, len(t) - 1, _CHECK_PIECE):
            bad = np.flatnonzero(np.diff(t[a : a + _CHECK_PIECE + 1]) <= 0)
            if len(bad):
                i = a + int(bad[0]) + 1
                raise McapFormatError(
                    "sample times must be strictly increasing",
                    where=f"{where} sample {i}",
                    expected=f"> {int(t[i - 1])}",
                    found=str(int(t[i])),
                )
    return t


# ------------------------------------------------------------------------------------------------
# SessionWriter
# ------------------------------------------------------------------------------------------------


class SessionWriter:
    """Write a session MCAP block by block (a live recording, or a whole one via :func:`write_session`).

    ::

        with SessionWriter("s.mcap", info, provenance=provenance(argv=sys.argv)) as w:
            for block in blocks:        # Recording of any number of samples
                w.append(block)
                w.flush()               # every sample so far durable (recoverable after a kill)
            w.set_qc(qc)
        # closed: s.mcap complete (summary written), s.mcap.partial gone

    Parameters
    ----------
    path
        Output file (``*.mcap``) or a folder (then ``session.mcap``, or ``fused.mcap`` when a
        calibration or orientations are given). Written as ``<path>.partial`` until closed (see the
        module docstring).
    info
        The ``omotion.session`` metadata (``append`` ignores each block's ``info`` and ``qc``).
    calibration
        ``omotion.calibration`` metadata, the ``calibration.json`` attachment and, when it has a
        magnetometer model, the ``/imu/mag_calibrated`` topic.
    orientations
        Whole-recording estimates, written to ``/orientation/<filter>`` and its ``/state`` with the
        blocks that hold their times; every estimate time must be a sample time.
    provenance
        ``omotion.provenance``, after ``omotion_version`` and ``library`` (see :func:`provenance`).
    overwrite
        Replace an existing output (and a leftover ``.partial``); otherwise
        :class:`~omotion.errors.OutputExistsError`.
    compression
        Chunk compression: ``"zstd"``, ``"lz4"`` or ``""``.
    with_mag
        Blocks carry ``mag`` (N, 3) µT (NaN rows without a sample) on ``/imu/mag``.
    extra_fields
        Extra per-sample columns on ``/imu/extra``: names (float64), a mapping name → numeric dtype,
        or :class:`ExtraColumn` objects; every block must have exactly these ``extra`` keys.
    with_truth
        Blocks carry ``truth`` (``/truth/orientation`` and the ``omotion.truth`` metadata).
    frame_id
        The ROS ``header.frame_id`` of every message.
    source_session
        The ``session.mcap`` the blocks were read from: the raw topics are then not copied but
        referenced (:mod:`omotion.mcap.source`: relative path, sha256, sample count and time span in
        ``omotion.source_session``; ``with_mag``, ``extra_fields`` and ``with_truth`` are ignored and
        the blocks' ``mag``, ``truth`` and ``extra`` too). The samples appended must be the session's
        (their count and first/last time are checked at :meth:`close`).
    full_state
        Write the ``/state`` topic of every orientation (default); False: of the first (main) one only,
        the others' Euler angles and σ are then derived from their quaternion and covariance on reading.
    zstd_level
        Of the chunks (default: :data:`FUSED_ZSTD_LEVEL` with orientations or ``source_session``, else
        the writer's).
    defer_metadata
        Write the records before the data (session info, QC, extra columns' dtypes) at
        :meth:`close` (see the module docstring); no :meth:`flush`.

    Blocks' ``time_ns`` must be strictly increasing within and across blocks
    (:class:`~omotion.errors.McapFormatError` otherwise, nothing of that block written).
    """

    _deferred = False  # defer_metadata (a class default for the parts of omotion.mcap.multi)
    _emitter: Emitter | None = None  # the thread of append(wait=False), started by the first one

    def __init__(
        self,
        path: str | os.PathLike[str],
        info: SessionInfo,
        *,
        calibration: Calibration | None = None,
        orientations: Sequence[Orientation] = (),
        provenance: Mapping[str, Any] | None = None,
        overwrite: bool = False,
        compression: str = "zstd",
        with_mag: bool = True,
        extra_fields: Sequence[str] | Mapping[str, Any] | Sequence[ExtraColumn] = (),
        with_truth: bool = False,
        frame_id: str = FRAME_ID,
        source_session: str | os.PathLike[str] | None = None,
        full_state: bool = True,
        zstd_level: int | None = None,
        defer_metadata: bool = False,
    ) -> None:
        self.path = output_path(path, fused=calibration is not None or bool(orientations))
        self.partial_path = self.path.with_name(self.path.name + PARTIAL_SUFFIX)
        where = str(self.path)
        self._where = where
        self._ns = ""  # sensor namespace (a part of a multi-sensor file, omotion.mcap.multi)
        self._source: SourceSession | None = None
        if source_session is not None:
            self._source = _source_record(source_session, self.path)
            with_mag, extra_fields, with_truth = False, (), False
        self._full_state = bool(full_state)
        self._init_sensor(info, calibration, orientations, with_mag, extra_fields, with_truth, frame_id)
        prov: dict[str, Any] = {"omotion_version": __version__, "library": LIBRARY}
        prov.update(provenance or {})
        self._provenance = prov
        self._flushed = False

        if self.path.exists() and not overwrite:
            raise OutputExistsError("output exists (use overwrite to replace it)", where=where)
        if self.partial_path.exists() and not overwrite:
            raise OutputExistsError(
                "an unfinished recording of this output exists (a writer that died?): salvage it with "
                f"`omotion recover {self.partial_path.name} -o {self.path.name}`, or use overwrite",
                where=str(self.partial_path),
            )
        self.path.parent.mkdir(parents=True, exist_ok=True)
        flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
        fd = os.open(self.partial_path, flags | getattr(os, "O_BINARY", 0), 0o666)
        self._fh = os.fdopen(fd, "wb", buffering=1 << 20)
        self._deferred = bool(defer_metadata)
        try:
            if zstd_level is None and (orientations or self._source is not None):  # a fused file
                zstd_level = FUSED_ZSTD_LEVEL
            spool = None
            if self._deferred:
                import tempfile

                spool = tempfile.TemporaryFile(dir=self.path.parent, prefix=".omotion-spool-")
            self._w = McapWriter(self._fh, compression=compression, zstd_level=zstd_level, spool=spool)
        except BaseException:
            self._fh.close()
            self.partial_path.unlink(missing_ok=True)
            raise

    # context manager ------------------------------------------------------------------------------
    def __enter__(self) -> SessionWriter:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if isinstance(exc, OSError) and exc.filename is None:
            exc.filename = str(self.path)  # a failed write (ENOSPC, EIO) names no file: name the output
        if exc_type is not None:
            self.abort()
            return
        try:
            self.close()
        except OSError as err:
            if err.filename is None:
                err.filename = str(self.path)
            self.abort()
            raise

    # public API -----------------------------------------------------------------------------------
    @property
    def samples_written(self) -> int:
        """Samples appended so far."""
        return self._n

    def set_qc(self, qc: QCReport) -> None:
        """The ``omotion.qc`` record (known at the end of a recording; the last call wins)."""
        self._check_open()
        self._qc = qc
        self._qc_written = False

    def set_info(self, info: SessionInfo) -> None:
        """The ``omotion.session`` record, replacing the constructor's (the last call wins; written
        again at :meth:`close` when the first one was already written).
        """
        self._check_open()
        self._info = info
        self._info_written = False

    def set_extra_columns(self, columns: Sequence[ExtraColumn]) -> None:
        """The ``/imu/extra`` columns' read-back dtypes, known at the end (``defer_metadata`` only):
        the same names and fields as declared, in the same order.
        """
        self._check_open()
        cols = list(columns)
        if [(c.name, c.field) for c in cols] != [(c.name, c.field) for c in self._columns]:
            raise McapFormatError(
                "extra columns differ from the declared ones",
                where=self._where,
                expected=str([c.name for c in self._columns]),
                found=str([c.name for c in cols]),
            )
        if cols == self._columns:
            return
        if not self._deferred and self._started:
            raise McapFormatError(
                "extra columns can change after the first block only with defer_metadata",
                where=self._where,
            )
        self._columns = cols
        if self._started:
            self._settle()
            meta = dict(self._w.channels[self._extra_cid].metadata)
            meta["columns"] = dumps([c.meta() for c in cols])
            self._w.set_channel_metadata(self._extra_cid, meta)

    def append(self, block: Recording, *, last: bool = False, wait: bool = True) -> None:
        """Append the samples of ``block`` (any number, after every sample appended before).

        Full chunks are written as they fill; the rest waits for the next block, :meth:`flush` or
        :meth:`close`. ``last=True`` says no block follows (the whole-recording metadata then goes
        before the data, see the module docstring); a later ``append`` is an error.

        ``wait=True`` (default): returns once the block's full chunks are compressed and written, so the
        caller may reuse ``block``'s arrays. ``wait=False``: returns once the block is checked and cut
        into chunks; a thread of the writer's (:class:`~omotion.mcap._emit.Emitter`) fills, compresses
        and writes them while the caller reads the next block (at most
        :data:`~omotion.mcap._emit.EMIT_BLOCKS` blocks waiting: the caller waits when it is that far
        ahead), so the caller must not change ``block``'s arrays afterwards. Writing by reference
        (``source_session``), the writer keeps the times as the time base of the orientation topics:
        a copy, or ``block.time_ns`` itself when it is read-only (``flags.writeable`` False: the
        caller's word that its values stay until the writer closes; ``fuse_to_file`` gives that).
        An error of that thread (a failed write) is raised by the next call. The bytes written are
        the same either way.
        """
        self._check_open()
        if wait:
            self._settle()
        if self._last_given:
            raise McapFormatError("append after the last block", where=self._where)
        where = f"{self._where} block {self._blocks}"
        s = self._samples_of(block, where)
        if len(s) and self._last_t is not None and int(s.t[0]) <= self._last_t:
            raise McapFormatError(
                "sample times must continue strictly increasing across blocks",
                where=f"{where} sample 0",
                expected=f"> {self._last_t}",
                found=str(int(s.t[0])),
            )
        self._note_truth(block)
        self._blocks += 1
        if last:
            self._last_given = True
        if not self._started:
            self._start(s, complete=last)
        # the chunks of this block: written here (wait) or handed to the emitter thread in one piece
        pieces: list[Samples] = []
        emit = self._emit if wait else pieces.append
        n = len(s)
        if n:
            self._last_t = int(s.t[-1])
            if self._first_t is None:
                self._first_t = int(s.t[0])
            self._n += n
            i = 0
            if self._pending_n:
                i = min(self._block - self._pending_n, n)
                self._pending.append(s.part(0, i).copy())
                self._pending_n += i
                if self._pending_n == self._block or (last and i == n):
                    self._emit_pending(emit)
            while n - i >= self._block:
                emit(s.part(i, i + self._block))
                i += self._block
            if i < n:
                if last:
                    emit(s.part(i, n))
                else:
                    self._pending.append(s.part(i, n).copy())
                    self._pending_n += n - i
        if wait:
            self._w.drain()  # every chunk of this block written: its arrays are free again
        elif pieces:
            if self._emitter is None:
                self._emitter = Emitter(self._emit)
            self._emitter.put(pieces)

    def _settle(self) -> None:
        """Wait until the emitter thread has written every block handed to it (and raise its error):
        before anything else touches the chunk writer.
        """
        if self._emitter is not None:
            self._emitter.wait()

    def flush(self) -> None:
        """Write every appended sample in complete chunks and make the file durable (fsync)."""
        self._check_open()
        if self._deferred:
            raise McapFormatError(
                "a writer with defer_metadata cannot flush (its metadata is written at close)",
                where=self._where,
            )
        if not self._started:
            self._start(None, complete=False)
        self._settle()
        self._emit_pending()
        self._w.drain()
        self._sync(first=not self._flushed)
        self._flushed = True

    def add_metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """Add a metadata record of the caller's (``omotion.record`` from the recorder, say) to the open
        file. The names this writer owns (``omotion.session``, ``.qc``, ``.calibration``, ``.provenance``,
        ``.truth``) are refused: their content comes from the constructor and :meth:`set_qc`. Metadata
        may sit anywhere in an MCAP data section; readers take the last record of a name.
        """
        self._check_open()
        if name in _OWN_METADATA:
            raise McapFormatError(
                "metadata name owned by the session writer",
                where=name,
                expected="a name other than " + ", ".join(sorted(_OWN_METADATA)),
            )
        if not self._started:
            self._start(None, complete=False)
        self._settle()
        self._w.add_metadata(name, encode_meta(dict(data)))

    def close(self) -> None:
        """Write the rest, the late metadata and the summary; fsync; rename to the final name.

        Inside :func:`omotion._io.deferred_sync` (a session of ``omotion run`` / ``batch``) the file is
        renamed first and synced by that block's thread while the session goes on (see the module
        docstring).
        """
        if self._closed:
            return
        try:
            if not self._started:
                self._start(None, complete=True)
            self._settle()
            self._stop_emitter()
            self._finish_sensor()
            self._check_source()
            self._w.finish()
            later = current_deferred_sync()
            if later is None:  # durable before it has its final name
                self._sync(first=not self._flushed)
                self._fh.close()
                os.replace(self.partial_path, self.path)
                fsync_folder(self.path.parent)
            else:  # renamed complete; durable once the session's sync thread is done (run.json waits)
                self._fh.flush()
                fd = os.dup(self._fh.fileno())
                try:
                    self._fh.close()
                    os.replace(self.partial_path, self.path)
                except BaseException:
                    os.close(fd)
                    raise
                later.submit(fd, self.path)
        except BaseException:
            self.abort()
            raise
        self._closed = True

    def abort(self) -> None:
        """Stop without finishing: the partial file is removed unless :meth:`flush` made some of it
        durable (then it is kept for ``omotion recover``).
        """
        if self._closed:
            return
        self._closed = True
        self._stop_emitter(cancel=True)
        self._w.close()
        try:
            self._fh.close()
        except OSError:
            pass
        if not self._flushed:
            self.partial_path.unlink(missing_ok=True)

    # internals ------------------------------------------------------------------------------------
    def _stop_emitter(self, *, cancel: bool = False) -> None:
        """End the emitter thread (``cancel``: the blocks not yet written are dropped; any error too)."""
        if self._emitter is not None:
            emitter, self._emitter = self._emitter, None
            emitter.stop(cancel=cancel)

    def _init_sensor(
        self,
        info: SessionInfo,
        calibration: Calibration | None,
        orientations: Sequence[Orientation],
        with_mag: bool,
        extra_fields: Sequence[str] | Mapping[str, Any] | Sequence[ExtraColumn],
        with_truth: bool,
        frame_id: str,
    ) -> None:
        """The state of one sensor's topics (``self._where`` and ``self._ns`` set before)."""
        self._info = info
        self._calibration = calibration
        full = getattr(self, "_full_state", True)
        self._orientations = [
            orientation_arrays(o, calibration, self._where, with_state=full or i == 0)
            for i, o in enumerate(orientations)
        ]
        self._with_mag = bool(with_mag)
        self._columns = declared_columns(extra_fields)
        self._with_truth = bool(with_truth)
        self._frame_id = frame_id
        self._qc: QCReport | None = None
        self._qc_written = False
        self._info_written = True  # by _start_sensor; False after a set_info
        self._extra_cid = 0
        self._truth_written = False
        self._truth_source = ""
        self._truth_params: dict[str, Any] = {}
        self._movement: list[np.ndarray] = []
        self._started = False
        self._closed = False
        self._last_given = False
        self._n = 0
        self._blocks = 0
        self._last_t: int | None = None
        self._first_t: int | None = None
        self._times: list[np.ndarray] = []
        self._names = {o.name for o in self._orientations}
        self._pending: list[Samples] = []
        self._pending_n = 0
        self._topics: list[Topic] = []
        self._block = 0
        self._free: dict[tuple[int, int], list[np.ndarray]] = {}
        self._offsets: dict[tuple[int, int], np.ndarray] = {}

    def _schemas_needed(self) -> set[str]:
        """The shared schemas this sensor's channels use (``imu``, ``mag``, ``quat``, ``state32``,
        ``state``: the float32 and float64 orientation-state messages).
        """
        cal = self._calibration
        need = {"imu"}
        by_reference = getattr(self, "_source", None) is not None
        if self._with_mag or (cal is not None and cal.mag is not None and not by_reference):
            need.add("mag")
        if self._with_truth:
            need.add("quat")
        with_state = [o for o in self._orientations if o.with_state]
        if any(o.state_float32 for o in with_state):
            need.add("state32")
        if not all(o.state_float32 for o in with_state):
            need.add("state")
        return need

    def _note_truth(self, block: Recording) -> None:
        """Keep what the ``omotion.truth`` record needs of ``block`` (until it is written)."""
        if block.truth is not None and self._with_truth and not self._truth_written:
            if not self._blocks:
                self._truth_source = block.truth.source
                self._truth_params = dict(block.truth.params)
            self._movement.append(np.array(block.truth.movement, dtype=bool))

    def _check_open(self) -> None:
        if self._closed:
            raise McapFormatError("the session writer is closed", where=self._where)

    def _sync(self, *, first: bool) -> None:
        self._fh.flush()
        os.fsync(self._fh.fileno())
        if first:  # the partial file's name is durable too
            fsync_folder(self.path.parent)

    def _samples_of(self, block: Recording, where: str) -> Samples:
        t = check_times(block.time_ns, where)
        n = len(t)
        acc = np.asarray(block.acc, dtype=np.float64)
        gyr = np.asarray(block.gyr, dtype=np.float64)
        if getattr(self, "_source", None) is not None:  # raw topics by reference: times only matter
            # the time base of add_orientation (8 B a sample): a copy, unless the caller gave it
            # read-only (fuse_to_file, whose recording's times stay as they are while it writes)
            self._times.append(t if not t.flags.writeable else t.copy())
            return Samples(t, acc, gyr, None, None, None)
        mag = None
        if self._with_mag:
            if block.mag is None:
                raise McapFormatError(
                    "block has no magnetometer samples", where=where, expected="mag (N, 3) µT"
                )
            mag = np.asarray(block.mag, dtype=np.float64)
        elif block.mag is not None:
            raise McapFormatError(
                "block has magnetometer samples but the writer was opened without",
                where=where,
                expected="with_mag=True",
            )
        quat = None
        if self._with_truth:
            if block.truth is None:
                raise McapFormatError("block has no truth", where=where, expected="truth (with_truth=True)")
            quat = np.asarray(block.truth.quat, dtype=np.float64)
            require_shape(quat, (n, 4), "truth quaternions must match the samples", where)
            mv = np.asarray(block.truth.movement, dtype=bool)
            require_shape(mv, (n,), "truth movement mask must match the samples", where)
        extra = None
        if self._columns:
            names = [c.name for c in self._columns]
            if set(block.extra) != set(names):
                raise McapFormatError(
                    "block's extra columns differ from the writer's",
                    where=where,
                    expected=str(sorted(names)),
                    found=str(sorted(block.extra)),
                )
            extra = (
                np.stack([c.encode(block.extra[c.name], n, where) for c in self._columns], axis=1)
                if n
                else np.zeros((0, len(self._columns)))
            )
        return Samples(t, acc, gyr, mag, quat, extra)

    def _finish_sensor(self) -> None:
        """Write this sensor's pending samples and its late metadata (truth, QC)."""
        self._emit_pending()
        for topic in self._topics:
            topic.finish()
        if self._with_truth and not self._truth_written:
            self._write_truth_meta()
        if not self._info_written:
            self._w.add_metadata(sensor_meta_name(self._ns, META_SESSION), encode_meta(self._info.to_dict()))
            self._info_written = True
        if not self._qc_written:
            qc = self._qc or QCReport(rows_read=self._n, rows_kept=self._n)
            self._w.add_metadata(sensor_meta_name(self._ns, META_QC), encode_meta(qc.to_dict()))

    def _start(self, first: Samples | None, *, complete: bool) -> None:
        """Header, schemas, channels and the metadata known now (before any chunk)."""
        self._w.start()
        sids = add_schemas(self._w, self._schemas_needed())
        # deferred: every record gets its place now and its final content at close (replaced there)
        self._start_sensor(sids, first, complete=complete or self._deferred)
        self._w.add_metadata(META_PROVENANCE, encode_meta(self._provenance))
        if self._deferred:
            self._qc_written = self._truth_written = self._info_written = False
        self._set_block()

    def _set_block(self) -> None:
        # no topic yet (a file by reference whose orientations come by add_orientation): as an
        # orientation topic's records (sensor_msgs/Imu) would cut them
        imu = record_dtype(BODY["imu"], len(self._frame_id) + 1).itemsize
        biggest = max((t.dtype.itemsize for t in self._topics), default=imu)
        self._block = int(np.clip(CHUNK_TARGET_BYTES // biggest, 64, 1 << 16))
        self._started = True

    def _start_sensor(self, sids: Mapping[str, int], first: Samples | None, *, complete: bool) -> None:
        """Channels and the metadata known now of this sensor, under its namespace."""
        w = self._w
        cal = self._calibration
        ns = self._ns
        frame_len = len(self._frame_id) + 1
        meta = {"frame_id": self._frame_id}
        sid_imu = sids["imu"]
        sid_mag, sid_quat = (sids.get(k, 0) for k in ("mag", "quat"))

        imu_dtype = record_dtype(BODY["imu"], frame_len)
        mag_dtype = record_dtype(BODY["mag"], frame_len)
        topics: list[Topic] = []
        source = getattr(self, "_source", None)
        if source is None:  # else the raw topics are the referenced session's
            cid = w.add_channel(sensor_topic(ns, TOPIC_IMU), sid_imu, {**meta, "units": "m/s^2, rad/s"})
            topics.append(ImuRawTopic(cid, imu_dtype))
        if self._with_mag:
            # the raw field and (with a magnetometer model) the calibrated one: same samples, µT → T
            cid = w.add_channel(sensor_topic(ns, TOPIC_MAG), sid_mag, {**meta, "units": "T"})
            topics.append(MagTopic(cid, mag_dtype, lambda v: v * UT_TO_T))
            if cal is not None and cal.mag is not None:
                apply = cal.mag.apply
                cid = w.add_channel(
                    sensor_topic(ns, TOPIC_MAG_CAL),
                    sid_mag,
                    {**meta, "units": "T", "model": "M = fitting · (m − offset)"},
                )
                topics.append(MagTopic(cid, mag_dtype, lambda v, apply=apply: apply(v) * UT_TO_T))
        if self._with_truth:
            cid = w.add_channel(
                sensor_topic(ns, TOPIC_TRUTH),
                sid_quat,
                {**meta, "source": self._truth_source, "order": "x, y, z, w; sensor -> ENU"},
            )
            topics.append(TruthTopic(cid, record_dtype(BODY["quat"], frame_len)))
        if self._columns:
            name, text = extra_schema([c.field for c in self._columns])
            sid_extra = w.add_schema(name, "ros2msg", text)
            columns = dumps([c.meta() for c in self._columns])
            cid = w.add_channel(sensor_topic(ns, TOPIC_EXTRA), sid_extra, {**meta, "columns": columns})
            self._extra_cid = cid
            topics.append(ExtraTopic(cid, record_dtype(extra_body(len(self._columns)), frame_len)))
        self._sids = dict(sids)
        for o in self._orientations:
            topics.extend(self._orientation_topics(o))
        self._topics = topics

        # metadata and attachment before the data, so a cut file keeps them
        w.add_metadata(sensor_meta_name(ns, META_SESSION), encode_meta(self._info.to_dict()))
        if source is not None:
            w.add_metadata(sensor_meta_name(ns, META_SOURCE), encode_meta(source.to_dict()))
        if self._qc is not None:
            w.add_metadata(sensor_meta_name(ns, META_QC), encode_meta(self._qc.to_dict()))
            self._qc_written = True
        if self._with_truth and complete:
            self._write_truth_meta()
        if cal is not None:
            w.add_metadata(sensor_meta_name(ns, META_CALIBRATION), encode_meta(cal.to_dict()))
            w.add_attachment(
                sensor_attachment_name(ns, CALIBRATION_ATTACHMENT),
                "application/json",
                cal.to_json().encode(),
                log_time=int(first.t[0]) if first is not None and len(first) else 0,
            )

    def _orientation_topics(self, o: OrientationArrays) -> list[Topic]:
        """The channels of one orientation (and of its state when written), added now."""
        w, meta = self._w, {"frame_id": self._frame_id}
        frame_len = len(self._frame_id) + 1
        topic = sensor_topic(self._ns, ORIENTATION_PREFIX + o.name)
        cid = w.add_channel(topic, self._sids["imu"], {**meta, **o.imu_meta})
        out: list[Topic] = [OrientationTopic(cid, record_dtype(BODY["imu"], frame_len), o, state=False)]
        if o.with_state:
            kind = "state32" if o.state_float32 else "state"
            if kind not in self._sids:  # an orientation added after the start (add_orientation)
                self._sids.update(add_schemas(w, {kind}))
            cid = w.add_channel(topic + STATE_SUFFIX, self._sids[kind], {**meta, **o.state_meta})
            body = state_body(o.diag.shape[1], float32=o.state_float32)
            out.append(OrientationTopic(cid, record_dtype(body, frame_len), o, state=True))
        return out

    def add_orientation(self, orientation: Orientation, *, state: bool = True) -> None:
        """Write one whole-recording estimate now: every message of ``/orientation/<filter>`` (and of
        its ``/state`` when ``state``), so that the caller can free it before running the next filter
        (``omotion fuse`` and ``run`` hold one filter's arrays at a time, not all of them).

        Only for a writer by reference (``source_session``) whose samples were all appended
        (``append(..., last=True)``: their times are the time base; every estimate time must be one).
        Its chunks follow those of the filters written before; MCAP readers merge channels by log time.
        """
        self._require_samples_done()
        o = orientation_arrays(orientation, self._calibration, self._where, with_state=state)
        if o.name in self._names:
            raise McapFormatError(f"filter {o.name!r} written twice", where=self._where)
        self._names.add(o.name)
        topics = self._orientation_topics(o)
        t = np.concatenate(self._times) if len(self._times) != 1 else self._times[0]
        for a in range(0, len(t), self._block):
            ts = t[a : a + self._block]
            self._emit(Samples(ts, ts, ts, None, None, None), topics)
        for topic in topics:
            topic.finish()
        self._w.drain()  # every chunk written: nothing of ``orientation`` is held any more

    def _require_samples_done(self) -> None:
        """An estimate is added only to an open writer by reference whose samples were all appended."""
        self._check_open()
        self._settle()
        if getattr(self, "_source", None) is None or not self._last_given:
            raise McapFormatError(
                "add_orientation writes into a fused file by reference after its last block",
                where=self._where,
                expected="SessionWriter(..., source_session=...) and append(..., last=True) first",
            )

    @property
    def orientation_block(self) -> int:
        """Samples per chunk of an orientation topic: :meth:`add_orientation_blocks` takes blocks of a
        multiple of it (the last one excepted), so that its chunks are those of :meth:`add_orientation`.
        """
        self._check_open()
        return self._block

    def add_orientation_blocks(self, blocks: Iterable[Orientation], *, state: bool = True) -> None:
        """:meth:`add_orientation` of an estimate given in consecutive blocks (each an Orientation of
        consecutive samples, of a multiple of :attr:`orientation_block` samples but the last): the
        same messages, chunks and channel metadata as the whole estimate, holding one block at a time.

        The channels are added with the first block's metadata; a later block whose metadata differs
        (flag names, diagnostics, their encoding, heading, parameters) is an error, as are blocks that
        do not cover every sample time once, in order.
        """
        self._require_samples_done()
        t = np.concatenate(self._times) if len(self._times) != 1 else self._times[0]
        topics: list[Topic] = []
        first = None
        pos = 0
        for block in blocks:
            o = orientation_arrays(block, self._calibration, self._where, with_state=state)
            if first is None:
                if o.name in self._names:
                    raise McapFormatError(f"filter {o.name!r} written twice", where=self._where)
                self._names.add(o.name)
                first = o
                topics = self._orientation_topics(o)
            elif (o.name, o.imu_meta, o.state_meta) != (first.name, first.imu_meta, first.state_meta):
                raise McapFormatError(
                    f"a block of filter {first.name!r} differs from the first in its metadata",
                    where=self._where,
                    expected="the same filter, flags, diagnostics, encoding, heading and parameters",
                    found=f"samples from {pos} on",
                )
            m = len(o.t)
            if m and pos % self._block:
                raise McapFormatError(
                    f"blocks of filter {o.name!r} are not cut on chunk boundaries",
                    where=self._where,
                    expected=f"blocks of a multiple of {self._block} samples but the last",
                    found=f"a block starting at sample {pos}",
                )
            for topic in topics:  # each topic now reads this block (its own times, from index 0)
                topic.o, topic.next = o, 0
            for a in range(pos, min(pos + m, len(t)), self._block):
                ts = t[a : min(a + self._block, pos + m)]
                self._emit(Samples(ts, ts, ts, None, None, None), topics)
            for topic in topics:
                topic.finish()
            pos += m
        if first is None or pos != len(t):
            raise McapFormatError(
                "Orientation blocks do not cover the samples",
                where=self._where,
                expected=f"{len(t)} samples",
                found=f"{pos}",
            )
        self._w.drain()

    def _check_source(self) -> None:
        """The samples appended are those of the referenced session (count, first and last time)."""
        src = getattr(self, "_source", None)
        if src is None:
            return
        got = (self._n, self._first_t, self._last_t)
        want = (src.samples, src.first_time_ns, src.last_time_ns) if src.samples else (0, None, None)
        if got != want:
            raise McapFormatError(
                f"the samples fused are not those of the session referenced ({src.file_name}): "
                "write a self-contained file (--standalone) or fuse the session as it is on disk",
                where=self._where,
                expected=f"{want[0]} samples from {want[1]} to {want[2]} ns",
                found=f"{got[0]} samples from {got[1]} to {got[2]} ns",
            )

    def _write_truth_meta(self) -> None:
        movement = np.concatenate(self._movement) if self._movement else np.zeros(0, dtype=bool)
        self._w.add_metadata(
            sensor_meta_name(self._ns, META_TRUTH),
            encode_meta(
                {
                    "source": self._truth_source,
                    "params": self._truth_params,
                    "n_samples": len(movement),
                    "movement_intervals": mask_to_intervals(movement),
                }
            ),
        )
        self._truth_written = True

    def _emit_pending(self, emit: Callable[[Samples], None] | None = None) -> None:
        if self._pending:
            s = self._pending[0] if len(self._pending) == 1 else Samples.concat(self._pending)
            self._pending, self._pending_n = [], 0
            (emit or self._emit)(s)

    def _emit(self, s: Samples, topics: Sequence[Topic] | None = None) -> None:
        """One chunk per channel (of ``topics``, default all) for the samples ``s`` (at most one
        block), in channel order.
        """
        for topic in self._topics if topics is None else topics:
            times, fill = topic.messages(s)
            k = len(times)
            if not k:
                continue
            key = (topic.channel_id, k)
            spare = self._free.get(key)
            r = spare.pop() if spare else template_records(k, topic.dtype, topic.channel_id, self._frame_id)
            offsets = self._offsets.get((topic.dtype.itemsize, k))
            if offsets is None:
                offsets = np.arange(k, dtype=np.uint64) * np.uint64(topic.dtype.itemsize)
                self._offsets[(topic.dtype.itemsize, k)] = offsets
            seq0, topic.seq = topic.seq, topic.seq + k

            def prepare(
                r: np.ndarray = r, times: Any = times, seq0: int = seq0, fill: Any = fill,
                whole: bool = topic.fills_header,
            ) -> None:  # fmt: skip
                if whole:
                    fill(r, times, seq0)
                else:
                    set_times(r, times, seq0)
                    fill(r)

            self._w.add_chunk(
                r.data,
                {topic.channel_id: (times, offsets)},
                on_done=lambda r=r, key=key: self._free.setdefault(key, []).append(r),
                prepare=prepare,
            )


def _source_record(session: str | os.PathLike[str], fused: Path) -> SourceSession:
    """The ``omotion.source_session`` record of ``session`` (never the output itself)."""
    if Path(session).resolve() == fused.resolve():
        raise McapFormatError(
            "a fused file cannot reference itself", where=str(fused), expected="another file (session.mcap)"
        )
    return source_session(session, fused)


def add_schemas(w: McapWriter, needed: set[str]) -> dict[str, int]:
    """Add the shared schemas ``needed`` (of ``imu``, ``mag``, ``quat``, ``state32``, ``state``) in
    this fixed order; their ids by kind.
    """
    sids: dict[str, int] = {}
    for kind, (name, text) in (
        ("imu", IMU_SCHEMA),
        ("mag", MAG_SCHEMA),
        ("quat", QUAT_STAMPED_SCHEMA),
        ("state32", STATE32_SCHEMA),
        ("state", STATE_SCHEMA),
    ):
        if kind in needed:
            sids[kind] = w.add_schema(name, "ros2msg", text)
    return sids


# ------------------------------------------------------------------------------------------------
# write_session
# ------------------------------------------------------------------------------------------------


def write_session(
    recording: Recording,
    path: str | os.PathLike[str],
    *,
    calibration: Calibration | None = None,
    orientations: Sequence[Orientation] = (),
    provenance: Mapping[str, Any] | None = None,
    overwrite: bool = False,
    compression: str = "zstd",
    source_session: str | os.PathLike[str] | None = None,
    full_state: bool = True,
    before_close: Callable[[SessionWriter], None] | None = None,
) -> Path:
    """Write a recording (and optionally its calibration and orientation estimates) as MCAP.

    One :class:`SessionWriter` with one ``append(recording, last=True)``.

    Parameters
    ----------
    recording
        The session. ``time_ns`` (N,) int64 UTC epoch ns, strictly increasing; ``acc`` (N, 3) m/s²;
        ``gyr`` (N, 3) rad/s; ``mag`` (N, 3) µT with NaN rows where the magnetometer had no sample.
    path
        Output file (``*.mcap``) or a folder, in which ``session.mcap`` is written (``fused.mcap``
        when a calibration or orientations are given).
    calibration
        Written as ``omotion.calibration`` metadata, the ``calibration.json`` attachment and, when it
        has a magnetometer model, the ``/imu/mag_calibrated`` topic.
    orientations
        Each written to ``/orientation/<filter>`` (sensor_msgs/Imu) and
        ``/orientation/<filter>/state`` (omotion_msgs/OrientationState); N estimates each.
    provenance
        ``omotion.provenance`` after ``omotion_version`` and ``library``; commands pass
        :func:`provenance` (command line, config hashes, their own fields).
    overwrite
        Replace an existing output; otherwise :class:`~omotion.errors.OutputExistsError`.
    source_session
        The ``session.mcap`` ``recording`` was read from (or written to): a fused file then references
        its raw topics instead of copying them (see :class:`SessionWriter`); None: self-contained.
    full_state
        Every orientation's ``/state`` topic (default), or only the first one's (False).
    before_close
        Called with the open writer after the last block, before it closes: more topics in the same
        file (e.g. :func:`omotion.mcap.segment.add_segment_tracks`).

    Returns
    -------
    Path
        The file written. It is written as ``<name>.partial`` and renamed when complete, so a
        reader never sees a half-written file under the final name.
    """
    fused = calibration is not None or bool(orientations)
    where = str(output_path(path, fused=fused))
    t = check_times(recording.time_ns, where)
    by_reference = source_session is not None
    columns = extra_columns(recording.extra, len(t), where) if recording.extra and not by_reference else []
    with SessionWriter(
        path,
        recording.info,
        calibration=calibration,
        orientations=orientations,
        provenance=provenance,
        overwrite=overwrite,
        compression=compression,
        with_mag=recording.mag is not None,
        extra_fields=columns,
        with_truth=recording.truth is not None,
        source_session=source_session,
        full_state=full_state,
    ) as w:
        w.set_qc(recording.qc)
        w.append(recording, last=True)
        if before_close is not None:
            before_close(w)
    return w.path
