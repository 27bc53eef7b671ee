"""The recording loop: read → split lines → decode → order → clock → journal → SessionWriter.

Every ``block_s`` (0.1 s) the lines received are decoded with the raw reader's functions
(:mod:`omotion.record.stream`), ordered by its rules (:mod:`omotion.record.order`, two rows of
look-ahead: the last two rows wait for the next block), appended to the journal
(:mod:`omotion.record.journal`, fsynced at least every 0.5 s) and, as one block, to the MCAP
``SessionWriter`` (flushed: chunks closed and fsynced, at least every ``flush_s`` = 1 s). A
``kill -9`` therefore loses at most the last second of the MCAP, and nothing of the journal.

Segments: a device restart (a new column row, or the time stepping back by more than 1 s: a counter
reset), ``split_s`` seconds of samples, end the segment's files; the next segment's files are
``<session>-002.mcap`` / ``<session>-002.raw.txt``, ... A reconnect continues the segment, its gap
recorded (``gap`` finding, ``connection_lost`` finding and the connection events).

Nothing a device sends is fatal: garbage bytes and malformed lines are skipped and recorded (finding
kinds of ``omotion ingest``, with journal line numbers; ``partial_line`` and ``garbage_bytes`` for
the recorder's own escapes, with their byte offsets). Errors are: a header the raw reader refuses
or that contradicts an option, an unwritable output (a full disk: the files so far stay
recoverable), a source away for longer than the reconnect timeout.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import math
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..conventions import NS_PER_S
from ..errors import IngestError, OmotionError, OutputExistsError
from ..ingest.profiles import DeviceProfile, load_profile
from ..ingest.raw_assemble import _session_info, _times_ns
from ..ingest.raw_findings import _META_RE, GAP_PERIODS, MAX_LINES_PER_FINDING
from ..ingest.rawwrite import format_iso8601_ns, parse_iso8601_ns
from ..records import FindingKind, Recording
from .clock import ClockFit, CounterUnwrap
from .journal import Journal, escaped_line
from .order import Decision, Sequencer
from .qc import FIRST_WHAT, KIND_WHAT, NUL_WHAT, merge_findings, order_findings, segment_qc
from .sources import Connection, SourceError, open_source
from .stream import Findings, Line, LineSplitter, StreamLayout, line_kind, synth_columns

log = logging.getLogger(__name__)

__all__ = ["RecordOptions", "Recorder", "RecordSummary", "RecordError", "DiskFullError", "record"]

#: Decode / order / append period, s.
BLOCK_S = 0.1
#: Longest time between two MCAP flushes (closed, fsynced chunks), s.
FLUSH_S = 1.0
#: Status line period, s.
STATUS_S = 1.0
#: Lines waiting for a column row (or for a first valid sample) before the recorder gives up on them.
MAX_PENDING_LINES = 100_000
#: on a signal (Ctrl-C) the lines already received are read before the files close: a read that
#: waits this long and gets nothing ends it (short: the device streams on, and what it sends after the
#: stop is not waited for), and it never takes longer than DRAIN_MAX_S
DRAIN_WAIT_S = 0.002
DRAIN_MAX_S = 0.5


class RecordError(OmotionError):
    """The recording cannot go on (a header the raw reader refuses, the source gone for good)."""


class DiskFullError(RecordError):
    """An output could not be written (full disk, I/O error): the files so far are recoverable."""


@dataclass(frozen=True)
class RecordOptions:
    """Options of one recording (the ``omotion record`` options).

    ``session`` (file stem; default: the device header's session, else ``rec-<UTC start>``),
    ``profile`` (device profile), ``sample_rate_hz`` (nominal rate, as ``--sample-rate``; must agree
    with a device header), ``duration_s`` (stop after this many seconds of samples), ``split_s`` (a
    new segment every so many seconds of samples), ``reconnect_timeout_s``, ``columns`` /
    ``time_column`` (the layout of a stream without a column row; default: from the profile and the
    field count), ``overwrite`` (replace existing outputs).
    """

    out_dir: Path
    session: str | None = None
    profile: str | None = None
    sample_rate_hz: float | None = None
    duration_s: float | None = None
    split_s: float | None = None
    reconnect_timeout_s: float = 60.0
    baud: int = 115200
    columns: tuple[str, ...] | None = None
    time_column: str | None = None
    overwrite: bool = False
    block_s: float = BLOCK_S
    flush_s: float = FLUSH_S
    compression: str = "zstd"


@dataclass
class SegmentSummary:
    index: int
    mcap: str
    journal: str
    samples: int = 0
    first_time_ns: int | None = None
    last_time_ns: int | None = None
    reason_end: str = ""
    findings: dict[str, int] = field(default_factory=dict)
    clock: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass
class RecordSummary:
    """What a recording did: its segments, why it stopped, the source's statistics and events."""

    source: str
    segments: list[SegmentSummary]
    stop_reason: str
    stats: dict[str, int]
    events: list[dict[str, Any]]
    elapsed_s: float
    samples: int

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["segments"] = [s.to_dict() for s in self.segments]
        return d


def _session_writer():
    from ..mcap import SessionWriter  # the streaming MCAP writer (DESIGN §5)

    return SessionWriter


def _is_disk_error(exc: BaseException) -> bool:
    return isinstance(exc, OSError) and exc.errno in (28, 5, 122, 27)  # ENOSPC, EIO, EDQUOT, EFBIG


class _Segment:
    """One output pair (MCAP + journal): header, layout, time base, order state, findings."""

    def __init__(
        self,
        rec: Recorder,
        index: int,
        header_lines: list[bytes],
        *,
        synth_from: _Segment | None = None,
        reason: str = "",
    ) -> None:
        self.rec = rec
        self.index = index
        self.header_lines = list(header_lines)  # device '#' lines (and its column row, once seen)
        self.layout: StreamLayout | None = None
        self.synth_from = synth_from  # previous segment whose layout a header-less segment continues
        self.reason_start = reason
        self.journal: Journal | None = None
        self.writer = None
        self.data: list[Line | bytes] = []  # data lines not yet decided (Line, or a prepared bytes line)
        self.candidates: list[Line] = []  # '#' lines after data: a new header if a column row follows
        self.unwrap = CounterUnwrap()
        self.seq = Sequencer()
        self.clock = ClockFit()
        self.start_ns: int | None = None
        self.samples = 0
        self.first_t: int | None = None
        self.last_t: int | None = None
        self.gaps: list[tuple[int, int, int]] = []  # (sample index after the gap, line, dt ns)
        self.period_ns: float | None = None
        self.extra_findings: dict[str, dict[str, Any]] = {}
        # monotonic time its oldest sample not yet flushed was received (None: all flushed)
        self.unflushed_since: float | None = None
        self.summary: SegmentSummary | None = None
        self.info = None
        self.paths: tuple[Path, Path] | None = None
        self.continue_from: _Segment | None = None
        self.mag_norm = float("nan")
        self.last_acc = None

    # -- names -----------------------------------------------------------------------------------
    def stem(self, session: str) -> str:
        return session if self.index == 1 else f"{session}-{self.index:03d}"

    # -- findings of the recorder's own kinds --------------------------------------------------------
    def note(self, kind: str, severity: str, what: str, line: int | None = None, example: str = "") -> None:
        f = self.extra_findings.setdefault(
            kind, {"severity": severity, "what": what, "count": 0, "lines": [], "example": example}
        )
        f["count"] += 1
        if line is not None and len(f["lines"]) < MAX_LINES_PER_FINDING:
            f["lines"].append(line)


class Recorder:
    """Records ``source`` into ``options.out_dir``. Call :meth:`run`; :meth:`stop` ends it cleanly."""

    def __init__(
        self,
        source: str,
        options: RecordOptions,
        *,
        status: Callable[[str], None] | None = None,
        on_block: Callable[[Recording], None] | None = None,
    ) -> None:
        self.source = source
        self.opt = options
        self.status = status
        self.on_block = on_block
        self.profile: DeviceProfile = load_profile(options.profile)
        self._stop = False
        self.stop_reason = ""
        self.splitter = LineSplitter()
        self.segments: list[_Segment] = []
        self.session: str | None = options.session
        self.session_first_t: int | None = None
        self.total_samples = 0
        self.conn: Connection | None = None
        self._t_start = time.monotonic()
        self._last_status = 0.0
        self.host = socket.gethostname()
        self.done = False
        self._warm_up()

    def _warm_up(self) -> None:
        """Import and run once what the first block needs (pandas' parser, the MCAP writer: ~1 s on a
        busy machine), so the first samples do not wait for imports.
        """
        _session_writer()
        lay = StreamLayout.from_header(
            b"time_ms,acc_x,acc_y,acc_z,gyr_x,gyr_y,gyr_z\n", "warm-up", self.profile, {}
        )
        lay.decode([b"0,0,0,1,0,0,0", b"10,0,0,1,0,0,0"], 2)

    # -- control ---------------------------------------------------------------------------------
    def stop(self, reason: str = "stopped") -> None:
        if not self._stop:
            self.stop_reason = reason
        self._stop = True

    @property
    def options_for_header(self) -> dict[str, Any]:
        d: dict[str, Any] = {}
        if self.opt.sample_rate_hz is not None:
            d["sample_rate_hz"] = self.opt.sample_rate_hz
        return d  # --session names the files; a device's own session name is kept, not contradicted

    # -- the loop ----------------------------------------------------------------------------------
    def run(self) -> RecordSummary:
        """Record until stopped (:meth:`stop`, ``duration_s``) or the source is lost for good."""
        self.opt.out_dir.mkdir(parents=True, exist_ok=True)
        self.conn = Connection(open_source(self.source, baud=self.opt.baud), self.opt.reconnect_timeout_s)
        conn = self.conn
        pending: list[Line] = []
        last_block = time.monotonic()
        was_open = False
        connection = 0
        error: BaseException | None = None
        try:
            while not self._stop:
                try:
                    chunk = conn.read(0.02)
                except SourceError:
                    self.stop_reason = "source lost (reconnect timeout)"
                    raise
                if chunk.connection != connection:
                    connection = chunk.connection
                if was_open and not conn.is_open:
                    cut = self.splitter.cut()
                    if cut is not None:
                        what = f"unterminated line at the end of connection {connection}"
                        pending.append(
                            Line(escaped_line(what, cut[0], cut[1]), cut[0], chunk.time_ns, connection)
                        )
                was_open = conn.is_open
                if chunk.data:
                    lines = self.splitter.feed(chunk.data, chunk.time_ns, chunk.connection)
                    conn.stats.lines += len(lines)
                    pending += lines
                now = time.monotonic()
                if pending and (now - last_block >= self.opt.block_s or len(pending) > 20_000):
                    self._process(pending, final=False)
                    pending = []
                    last_block = now
                self._housekeeping(now)
            if self.stop_reason.startswith("signal"):
                pending += self._drain(conn)
            if pending:
                self._process(pending, final=False)
        except BaseException as exc:  # noqa: BLE001 - finish the files whatever stopped the loop
            error = exc
        try:
            self._finish_all(final_reason=self.stop_reason or "stopped")
        except BaseException as exc:  # noqa: BLE001
            if error is None:
                error = exc
        conn.close()
        if error is not None:
            if _is_disk_error(error):
                files = ", ".join(str(s.summary.mcap) for s in self.segments if s.summary) or "none"
                raise DiskFullError(
                    f"output not writable ({error.strerror or error}): recording stopped; the files so far "
                    f"are kept ({files}); finish them with `omotion recover` or by running `omotion record` "
                    "again into the same folder",
                    where=str(self.opt.out_dir),
                ) from error
            if isinstance(error, SourceError):
                raise RecordError(str(error)) from error
            raise error
        return self.summary()

    def _drain(self, conn: Connection) -> list[Line]:
        """The lines already received by the system when a signal stopped the loop (Ctrl-C): they
        were sent before the user asked to stop, so they are kept. Reads until the connection has
        nothing waiting (a read that waits ``DRAIN_WAIT_S`` returns nothing), for at most
        ``DRAIN_MAX_S`` (a device streams on: what arrives after the stop is not waited for).
        """
        lines: list[Line] = []
        end = time.monotonic() + DRAIN_MAX_S
        while conn.is_open and time.monotonic() < end:
            try:
                chunk = conn.read(DRAIN_WAIT_S)
            except SourceError:
                break
            if not chunk.data:
                break
            got = self.splitter.feed(chunk.data, chunk.time_ns, chunk.connection)
            conn.stats.lines += len(got)
            lines += got
        return lines

    def summary(self) -> RecordSummary:
        conn = self.conn
        return RecordSummary(
            source=self.source,
            segments=[s.summary for s in self.segments if s.summary is not None],
            stop_reason=self.stop_reason or "stopped",
            stats=conn.stats.to_dict() if conn else {},
            events=[e.to_dict() for e in (conn.events if conn else [])],
            elapsed_s=time.monotonic() - self._t_start,
            samples=self.total_samples,
        )

    # -- housekeeping ------------------------------------------------------------------------------
    def _housekeeping(self, now: float) -> None:
        seg = self.segments[-1] if self.segments else None
        if seg is not None and seg.summary is None:  # an ended segment's files are closed
            if seg.journal is not None:
                seg.journal.maybe_sync(now)
            # flushed early enough that no sample waits longer than flush_s, counted from when its oldest
            # unflushed sample was received (so also the ones that waited for the segment's header and
            # the file's opening); a busy machine delays the loop (block_s + 0.2 s of margin)
            since = seg.unflushed_since
            if (
                seg.writer is not None
                and since is not None
                and now - since >= self.opt.flush_s - self.opt.block_s - 0.2
            ):
                seg.writer.flush()
                seg.unflushed_since = None
        if self.status is not None and now - self._last_status >= STATUS_S:
            self._last_status = now
            self.status(self.status_line())

    def status_line(self) -> str:
        el = time.monotonic() - self._t_start
        seg = self.segments[-1] if self.segments else None
        rate = float("nan")
        drops = 0
        norm = float("nan")
        angles = ""
        if seg is not None and seg.samples > 1 and seg.first_t is not None and seg.last_t is not None:
            rate = (seg.samples - 1) / max((seg.last_t - seg.first_t) / NS_PER_S, 1e-9)
            drops = (
                sum(max(0, round(dt / seg.period_ns) - 1) for _, _, dt in seg.gaps) if seg.period_ns else 0
            )
            norm = seg.mag_norm
            if seg.last_acc is not None:
                ax, ay, az = seg.last_acc
                roll = math.degrees(math.atan2(ay, az))
                pitch = math.degrees(math.atan2(-ax, math.hypot(ay, az)))
                angles = f"  roll {roll:6.1f}°  pitch {pitch:6.1f}°"
        conn = self.conn
        state = "connected" if conn is not None and conn.is_open else "waiting for the device"
        return (
            f"[{el:7.1f} s] {state}  samples {self.total_samples}  rate {rate:7.2f} Hz  drops {drops}  "
            f"|mag| {norm:5.1f} µT{angles}"
        )

    # -- line handling -------------------------------------------------------------------------------
    def _current(self) -> _Segment:
        if not self.segments or self.segments[-1].summary is not None:
            prev = self.segments[-1] if self.segments else None
            seg = _Segment(self, len(self.segments) + 1, [], synth_from=prev, reason="continued")
            self.segments.append(seg)
        return self.segments[-1]

    def _process(self, lines: list[Line], *, final: bool) -> None:
        for ln in lines:
            if self._stop and self.stop_reason.startswith("duration"):
                break
            seg = self._current()
            kind = line_kind(ln.data)
            if kind == "binary":
                ln = dataclasses.replace(ln, data=escaped_line(NUL_WHAT, ln.offset, ln.data))
                kind = "comment"
            elif ln.first and kind not in ("meta", "comment", "blank", "columns"):
                ln = dataclasses.replace(
                    ln, data=escaped_line(FIRST_WHAT.format(ln.connection), ln.offset, ln.data)
                )
                kind = "comment"
            if seg.layout is None:
                if kind in ("meta", "comment", "blank"):
                    seg.header_lines.append(ln.data)
                elif kind == "columns":
                    seg.header_lines.append(ln.data)
                    try:
                        self._set_layout(seg)
                    except IngestError:
                        if not ln.first:
                            raise
                        # the first bytes of a connection that only look like a column row
                        seg.header_lines[-1] = escaped_line(
                            FIRST_WHAT.format(ln.connection), ln.offset, ln.data
                        )
                else:
                    self._synth_layout(seg, ln)
                    seg.data.append(ln)
                continue
            if kind == "meta" or (kind == "comment" and not ln.data.startswith(b"#!")):
                seg.candidates.append(ln)  # a new header if a column row follows, else comments
                continue
            if kind == "columns":  # the device restarted: its header again
                header = [c.data for c in seg.candidates] + [ln.data]
                seg.candidates = []
                self._decide(seg, final=True)
                self._end_segment(seg, "device restart (new header)")
                new = _Segment(self, len(self.segments) + 1, header, reason="device restart (new header)")
                self.segments.append(new)
                self._set_layout(new)
                continue
            if seg.candidates:
                seg.data.extend(seg.candidates)
                seg.candidates = []
            seg.data.append(ln)
        seg = self.segments[-1] if self.segments else None
        if (
            seg is not None
            and seg.summary is None
            and seg.layout is not None
            and not (self._stop and self.stop_reason.startswith("duration"))
        ):
            self._decide(seg, final=final)

    def _set_layout(self, seg: _Segment) -> None:
        seg.layout = StreamLayout.from_header(
            b"\n".join(seg.header_lines) + b"\n", "journal", self.profile, self.options_for_header
        )

    def _synth_layout(self, seg: _Segment, first: Line) -> None:
        """A header for a stream that sent none: the previous segment's, or the profile's."""
        prev = seg.synth_from
        what = (
            b"the previous segment's header"
            if prev and prev.layout
            else b"the device profile and the options"
        )
        kept = list(seg.header_lines)  # what came before (device '#' lines, escapes) stays first
        have = {
            m.group(1).lower()
            for m in (_META_RE.match(x.decode("utf-8", "replace").strip()) for x in kept)
            if m
        }
        lines = kept + [
            b"#! omotion record: the device sent no header here; the header lines below, up to the "
            b"column row, come from " + what
        ]
        if prev is not None and prev.layout is not None:
            meta = dict(prev.layout.header.meta)
            cols_raw = prev.layout.header.delimiter.join(prev.layout.header.raw_columns)
        else:
            meta = {"omotion_format": "1"}
            for s in ("acc", "gyr", "mag"):
                u = getattr(self.profile, f"{s}_unit")
                if u is not None:
                    meta[f"{s}_unit"] = u
            if self.opt.columns:
                cols_raw = ",".join(self.opt.columns)
            else:
                got = synth_columns(self.profile, first.data, self.opt.time_column)
                if got is None:
                    raise RecordError(
                        "cannot tell the columns of a stream without a column row",
                        where=f"{self.source}: stream byte {first.offset}",
                        expected="a line of time, acc x/y/z, gyr x/y/z [, mag x/y/z [, extras]] fields "
                        "(or give --columns)",
                        found=repr(first.data[:80]),
                    )
                cols, delim = got
                cols_raw = delim.join(cols)
        if self.opt.sample_rate_hz is not None:
            meta["sample_rate_hz"] = format(float(self.opt.sample_rate_hz), ".10g")
        if self.session is not None:
            meta["session"] = self.session
        meta.pop("start_time", None)  # added when the first sample is known
        meta = {k: v for k, v in meta.items() if k not in have}
        seg.header_lines = lines + [f"# {k}: {v}".encode() for k, v in meta.items()] + [cols_raw.encode()]
        self._set_layout(seg)

    # -- decoding and deciding -----------------------------------------------------------------------
    def _times(
        self,
        lay: StreamLayout,
        table: np.ndarray,
        lines: np.ndarray,
        unwrap: CounterUnwrap,
        findings,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(device time ns since the time base (N,), valid (N,), wrapped here (N,)) of decoded rows."""
        col = table[:, lay.layout.time_index]
        n = len(col)
        if lay.time_kind == "counter_us32":
            rel_us, valid, wrapped = unwrap.feed(col)
            return rel_us * 1000, valid, wrapped
        scale = {"ms": 1e6, "s": 1e9, "us": 1e3}[lay.time_kind]
        valid = np.abs(col * scale) <= 9.0e18
        rel = np.zeros(n, dtype=np.int64)
        rel[valid] = _times_ns(col[valid], lay.time_kind, lines[valid], "journal", findings)
        return rel, valid, np.zeros(n, dtype=bool)

    def _scratch(self, lay: StreamLayout, raw: list[bytes], first_line: int, unwrap_of: _Segment) -> _Decoded:
        """Decode ``raw`` once, into a findings collection of its own and with a copy of the counter
        state: a cut may still send some of these lines to the next segment.
        """
        saved = lay.findings
        lay.findings = Findings("journal")
        try:
            table, lns = lay.decode(raw, first_line)
            rel, valid, wrapped = self._times(lay, table, lns, copy.deepcopy(unwrap_of.unwrap), lay.findings)
            return _Decoded(table, lns, rel, valid, wrapped, lay.findings)
        finally:
            lay.findings = saved

    def _decide(self, seg: _Segment, *, final: bool) -> None:
        """Commit what can be decided of ``seg.data``; end the segment where a cut falls."""
        if not seg.data or seg.summary is not None:
            return
        lay = seg.layout
        assert lay is not None
        raw = [x.data for x in seg.data]
        header_needed = seg.journal is None
        first_line = len(self._final_header(seg, 0)) + 1 if header_needed else seg.journal.lines + 1
        sc = self._scratch(lay, raw, first_line, seg)
        lns, rel = sc.lns[sc.valid], sc.rel[sc.valid]
        if header_needed:
            if len(rel) == 0:
                if len(seg.data) > MAX_PENDING_LINES:
                    raise RecordError(
                        "no valid sample in the stream",
                        where=self.source,
                        expected="sample lines after the header",
                        found=f"{len(seg.data)} lines without one",
                    )
                if not final:
                    return
                self._start_segment(seg, rel_first=0, recv_ns=seg.data[0].time_ns)
            else:
                self._start_segment(
                    seg, rel_first=int(rel[0]), recv_ns=seg.data[int(lns[0]) - first_line].time_ns
                )
        t = seg.start_ns + rel
        d = seg.seq.decide(t, final=final)
        n_dec = d.n
        end_reason = "device restart (counter reset)" if d.restart else ""
        kept_t = t[:n_dec][d.keep]
        cut_kept = None
        if self.opt.split_s and len(kept_t):
            first = seg.first_t if seg.first_t is not None else int(kept_t[0])
            over = np.flatnonzero(kept_t - first >= round(self.opt.split_s * NS_PER_S))
            if len(over):
                cut_kept, end_reason = int(over[0]), f"split every {self.opt.split_s:g} s"
        if self.opt.duration_s is not None and len(kept_t):
            sf = self.session_first_t if self.session_first_t is not None else int(kept_t[0])
            over = np.flatnonzero(kept_t - sf >= round(self.opt.duration_s * NS_PER_S))
            if len(over) and (cut_kept is None or int(over[0]) <= cut_kept):
                cut_kept, end_reason = int(over[0]), f"duration {self.opt.duration_s:g} s reached"
        if cut_kept is not None:
            n_dec = int(np.flatnonzero(d.keep)[cut_kept])
        d = Decision(n_dec, d.keep[:n_dec], d.spike[:n_dec], d.dup[:n_dec], d.back[:n_dec], False)
        if end_reason:
            commit = int(lns[n_dec]) - first_line  # the lines before the row where the cut falls
        elif final:
            commit = len(raw)
        else:
            commit = int(lns[n_dec - 1]) - first_line + 1 if n_dec else 0
        if commit or n_dec:
            self._commit(seg, raw[:commit], sc, t[:n_dec], lns[:n_dec], d)
        rest = seg.data[commit:]
        seg.data = rest
        if not end_reason:
            return
        seg.data = []
        self._end_segment(seg, end_reason)
        if end_reason.startswith("duration"):
            self.stop(end_reason)
            return
        new = _Segment(self, len(self.segments) + 1, [], synth_from=seg, reason=end_reason)
        new.continue_from = seg if end_reason.startswith("split") else None
        self.segments.append(new)
        self._synth_layout(new, rest[0])
        new.data = rest
        self._decide(new, final=final)

    def _final_header(self, seg: _Segment, start_ns: int) -> list[bytes]:
        """The segment's header lines as the journal gets them (a start_time added when missing)."""
        lines = list(seg.header_lines)
        lay = seg.layout
        if lay is not None and "start_time" not in lay.header.meta:
            why = (
                b"the time of this segment's first sample"
                if seg.continue_from is not None
                else b"the host receive time of the first sample"
            )
            add = [
                b"#! omotion record: start_time added: " + why,
                b"# start_time: " + format_iso8601_ns(start_ns).encode(),
            ]
            if self.session is not None and "session" not in lay.header.meta:
                add.append(f"# session: {self.session}".encode())
            lines = lines[:-1] + add + lines[-1:]
        return lines

    def _start_segment(self, seg: _Segment, *, rel_first: int, recv_ns: int) -> None:
        """Open the journal and the MCAP writer of ``seg``: its time base is now known."""
        lay = seg.layout
        assert lay is not None
        start_text = lay.header.meta.get("start_time")
        cont = seg.continue_from
        if start_text:
            start_ns = parse_iso8601_ns(start_text)[0]
        elif cont is not None and lay.time_kind != "counter_us32":
            start_ns = cont.start_ns  # time_ms continues the previous segment's time base
        elif cont is not None:
            # the counter continues: this segment's first row, in the previous segment's time base
            raw = [x.data for x in seg.data]
            sc = self._scratch(lay, raw, 1, cont)
            rel = sc.rel[sc.valid]
            start_ns = int(cont.start_ns + rel[0]) if len(rel) else recv_ns
        else:
            start_ns = recv_ns - (rel_first if lay.time_kind != "counter_us32" else 0)
        if self.session is None:
            self.session = lay.header.meta.get("session") or "rec-" + format_iso8601_ns(recv_ns)[:19].replace(
                ":", ""
            )
        header = self._final_header(seg, start_ns)
        # parse the final header again, as ingest will: line numbers and keys are the journal's
        findings, dc = lay.findings, lay.decimal_comma
        seg.header_lines = header
        seg.layout = lay = StreamLayout.from_header(
            b"\n".join(header) + b"\n", "journal", self.profile, self.options_for_header
        )
        lay.findings, lay.decimal_comma = findings, dc
        seg.start_ns = start_ns
        stem = seg.stem(self.session)
        mpath, jpath = self.opt.out_dir / f"{stem}.mcap", self.opt.out_dir / f"{stem}.raw.txt"
        for p in (mpath, jpath):
            if p.exists() and not self.opt.overwrite:
                raise OutputExistsError("output exists (use --overwrite or another --session)", where=str(p))
        seg.paths = (mpath, jpath)
        seg.journal = Journal(jpath, overwrite=self.opt.overwrite)
        seg.journal.write_lines(header)
        nominal = lay.merged("sample_rate_hz")
        nominal_hz = float(str(nominal).replace(",", ".")) if nominal is not None else None
        rate = nominal_hz or self.profile.nominal_rate_hz
        seg.period_ns = NS_PER_S / rate if rate else None
        info = _session_info(
            lay.header,
            self.options_for_header,
            jpath,
            self.profile,
            start_text or format_iso8601_ns(start_ns),
            start_ns,
            nominal_hz,
            nominal_hz or float("nan"),
            None,
        )
        seg.info = dataclasses.replace(info, source_name=jpath.name)
        seg.writer = _session_writer()(
            mpath,
            seg.info,
            provenance={"recorder": "omotion record", "source": self.source, "host": self.host},
            overwrite=self.opt.overwrite,
            compression=self.opt.compression,
        )
        seg.writer.__enter__()

    def _record_meta(self, seg: _Segment) -> dict[str, Any]:
        conn = self.conn
        model = seg.clock.model()
        return {
            "source": self.source,
            "host": self.host,
            "omotion_version": __version__,
            "segment": seg.index,
            "segment_start": seg.reason_start,
            "segment_end": seg.summary.reason_end if seg.summary else "",
            "journal": seg.journal.path.name if seg.journal else "",
            "connection_events": [e.to_dict() for e in (conn.events if conn else [])],
            "stats": conn.stats.to_dict() if conn else {},
            "clock": model.to_dict() if model else None,
            "time_base": "time_ns = start_time_ns + device time (unwrapped counter or time_ms); "
            "UTC of a sample = clock.host_ref_ns + clock.slope * (time_ns - clock.device_ref_ns)",
        }

    def _commit(
        self, seg: _Segment, raw: list[bytes], sc: _Decoded, t: np.ndarray, lns: np.ndarray, d: Decision
    ) -> None:
        """Write ``raw`` (the first lines of ``seg.data``) to the journal and its kept rows to the MCAP.

        ``sc``: the decoded lines (their findings are kept for the lines committed); ``t``, ``lns``,
        ``d``: the decided rows' times, journal lines and decision.
        """
        lay = seg.layout
        assert lay is not None and seg.journal is not None
        first_line = seg.journal.lines + 1
        end_line = first_line + len(raw)
        items = seg.data[: len(raw)]
        k = int(np.searchsorted(sc.lns, end_line))  # decoded rows among the committed lines
        merge_findings(lay.findings, sc.findings, end_line)
        seg.unwrap.feed(sc.table[:k, lay.layout.time_index]) if lay.time_kind == "counter_us32" else None
        valid, wrapped, lns_c = sc.valid[:k], sc.wrapped[:k], sc.lns[:k]
        if (~valid).any():
            lay.findings.add(
                FindingKind.INVALID_COUNTER,
                "warning",
                "rows with a time that is not a valid counter skipped",
                lns_c[~valid],
                count=int((~valid).sum()),
            )
        if wrapped.any():
            lay.findings.add(
                FindingKind.TIME_WRAP,
                "info",
                "the 32-bit microsecond counter wrapped at 2**32 (unwrapped)",
                lns_c[wrapped],
                count=int(wrapped.sum()),
            )
        table = sc.table[:k][valid][: d.n]
        seg.seq.commit(t, d)
        order_findings(lay.findings, lns, d)
        off = seg.journal.write_lines(raw)
        for i, b in enumerate(raw):
            if b.startswith(b"#! ") and b" at stream byte " in b:
                garbage = b.startswith(b"#! " + NUL_WHAT.encode())
                kind = FindingKind.GARBAGE_BYTES if garbage else FindingKind.PARTIAL_LINE
                seg.note(kind, "warning", KIND_WHAT[kind], first_line + i, f"journal byte offset {off}")
            off += len(b) + 1
        seg.journal.maybe_sync()
        keep = np.flatnonzero(d.keep)
        if len(keep) == 0:
            return
        tk, lk = t[keep], lns[keep]
        acc, gyr, mag, extra = lay.arrays(table[keep])
        if seg.last_t is not None:
            steps, after, after_lines = (
                np.diff(np.concatenate([[seg.last_t], tk])),
                seg.samples + np.arange(len(tk)),
                lk,
            )
        else:
            steps, after, after_lines = np.diff(tk), seg.samples + 1 + np.arange(len(tk) - 1), lk[1:]
        if seg.period_ns:
            for j in np.flatnonzero(steps > GAP_PERIODS * seg.period_ns):
                seg.gaps.append((int(after[j]), int(after_lines[j]), int(steps[j])))
        # clock: the last row of each read is a point (the rows before it waited in buffers)
        recv = np.array([items[int(x) - first_line].time_ns for x in lk], dtype=np.int64)
        for j in np.flatnonzero(np.diff(np.concatenate([recv, [-1]])) != 0):
            seg.clock.add(int(tk[j]), int(recv[j]))
        block = Recording(time_ns=tk, acc=acc, gyr=gyr, mag=mag, info=seg.info, extra=extra)
        seg.writer.append(block)
        if seg.unflushed_since is None:
            # the age of the block's oldest line, on the monotonic clock; a segment's first samples
            # waited an unknown time before they could be read (the connection's buffer, the header):
            # due at once (CI: a recorder slow to start lost all 1.15 s sent before a kill -9)
            seg.unflushed_since = (
                -float("inf")
                if seg.first_t is None
                else time.monotonic() - max(time.time_ns() - int(recv.min()), 0) / 1e9
            )
        if self.on_block is not None:
            try:
                self.on_block(block)
            except Exception:  # noqa: BLE001 - a viewer never stops the file path
                log.exception("live view failed")
        if seg.first_t is None:
            seg.first_t = int(tk[0])
        if self.session_first_t is None:
            self.session_first_t = int(tk[0])
        seg.last_t = int(tk[-1])
        seg.samples += len(tk)
        self.total_samples += len(tk)
        if mag is not None:
            fin = np.flatnonzero(np.isfinite(mag[:, 0]))
            if len(fin):
                seg.mag_norm = float(np.linalg.norm(mag[fin[-1]]))
        seg.last_acc = tuple(float(x) for x in acc[-1])

    def _end_segment(self, seg: _Segment, reason: str) -> None:
        if seg.summary is not None:
            return
        paths = seg.paths or ("", "")
        seg.summary = SegmentSummary(
            seg.index, str(paths[0]), str(paths[1]), seg.samples, seg.first_t, seg.last_t, reason
        )
        if seg.writer is not None:
            qc = segment_qc(
                seg.layout.findings if seg.layout else None,
                seg.gaps,
                seg.period_ns,
                seg.extra_findings,
                seg.samples,
            )
            seg.summary.findings = {q.kind: q.count for q in qc.findings}
            model = seg.clock.model()
            seg.summary.clock = model.to_dict() if model else None
            try:
                seg.writer.set_qc(qc)
                seg.writer.add_metadata(META_RECORD, self._record_meta(seg))
                seg.writer.close()
            finally:
                if seg.journal is not None:
                    seg.journal.close()
        elif seg.journal is not None:
            seg.journal.close()

    def _finish_all(self, *, final_reason: str) -> None:
        err = None
        i = 0
        while i < len(self.segments):  # a final decision may still split off a segment
            seg = self.segments[i]
            i += 1
            if seg.summary is not None:
                continue
            try:
                if not final_reason.startswith("duration"):
                    seg.data.extend(seg.candidates)
                    seg.candidates = []
                    if seg.layout is not None:
                        self._decide(seg, final=True)
                if seg.summary is None:
                    self._end_segment(seg, final_reason)
            except BaseException as exc:  # noqa: BLE001 - close every segment
                err = err or exc
                if seg.summary is None:
                    seg.summary = SegmentSummary(
                        seg.index, "", "", seg.samples, seg.first_t, seg.last_t, f"not finished: {exc}"
                    )
        self.done = True
        if err is not None:
            raise err


@dataclass
class _Decoded:
    """Decoded lines: table (N, ncols), journal lines (N,), device time ns, valid and wrapped (N,)
    masks, and the findings of those lines.
    """

    table: np.ndarray
    lns: np.ndarray
    rel: np.ndarray
    valid: np.ndarray
    wrapped: np.ndarray
    findings: Any


#: Name of the recorder's metadata record (source, host, connection events, clock model).
META_RECORD = "omotion.record"


def record(source: str, options: RecordOptions, **kw: Any) -> RecordSummary:
    """Record ``source`` (see :class:`Recorder`)."""
    return Recorder(source, options, **kw).run()
