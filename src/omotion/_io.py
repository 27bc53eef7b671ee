"""Low-level file helpers shared by every writer: write to a temporary name, rename when complete.

A reader (or a crash) never sees a half-written output: the content goes to a hidden temporary file in
the same folder as the target (so the rename stays on one file system and is atomic), which replaces
the target only when the block finished without an exception. On any exception, including
``KeyboardInterrupt``, the temporary file is removed and the target is left as it was (absent, or
its previous content).

The helpers do not check whether the target exists (callers raise
:class:`~omotion.errors.OutputExistsError` before writing) and do not create the parent folder.
The temporary file is opened with :func:`open`, so the output gets the usual permissions
(``0o666`` less the umask), as a plain ``open(path, "w")`` would give it.

Temporary names are recognisable: ``.<target>.omotion.<pid>.<n>.tmp``. A process killed with
``kill -9`` (or a power cut) cannot remove its temporary file; the next atomic write of the same
target removes it once its pid is no longer a live process (:func:`remove_stale_temps`), and
``omotion run`` cleans its whole output folder the same way while it holds the folder's lock.

Also here, because every command needs them:

* :func:`refuse_input_overwrite`: an output that is one of the inputs (same path, a symlink or a hard
  link to it) is refused, even with ``--overwrite``.
* :func:`folder_lock`: one OS-level lock (``flock``) per output folder, held by one run at a time; a
  lock file left by a dead process does not block (the kernel drops the lock with the process).
* :func:`read_json` / :func:`loads_json`: the one way omotion reads a JSON file it is given
  (``calibration.json``, a stored calibration, ``run.json``): a file larger than
  :data:`MAX_JSON_BYTES` or nested deeper than :data:`MAX_JSON_DEPTH` is refused before
  :func:`json.loads` builds anything, so no input can make a command use memory out of proportion.
* :func:`fsync_folder`, :func:`deferred_sync` and :class:`DeferredSync`: the one place omotion calls
  ``fsync`` for a finished file (the session writer's ``session.mcap`` and ``fused.mcap``), either at
  once or, inside :func:`deferred_sync` (a session of ``omotion run`` / ``batch``), on a background
  thread while the session goes on; the session's ``run.json`` is written only once they are done.
"""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import json
import logging
import os
import re
import socket
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from contextvars import ContextVar
from datetime import UTC, datetime
from itertools import accumulate, repeat
from pathlib import Path
from typing import IO, Any

from .errors import FolderLockedError, InputOverwriteError, OmotionError

try:
    import fcntl
except ImportError:  # Windows
    fcntl = None  # type: ignore[assignment]

__all__ = [
    "LOCK_NAME",
    "DeferredSync",
    "atomic_path",
    "atomic_write",
    "current_deferred_sync",
    "deferred_sync",
    "folder_lock",
    "fsync_folder",
    "loads_json",
    "read_json",
    "read_lock_holder",
    "refuse_input_overwrite",
    "remove_stale_temps",
]

log = logging.getLogger(__name__)

_WRITE_MODES = ("w", "wb", "wt")
_counter = itertools.count()
#: The mark in every temporary name (``.<target>.omotion.<pid>.<n>.tmp``).
TEMP_MARK = "omotion"
_TEMP_RE = re.compile(r"^\.(?P<target>.+)\." + TEMP_MARK + r"\.(?P<pid>\d+)\.(?P<n>\d+)\.tmp$")
# the names written by omotion before the mark was added (matched only for targets named by the caller)
_LEGACY_RE = re.compile(r"^\.(?P<target>.+)\.(?P<pid>\d+)\.(?P<n>\d+)\.tmp$")
# a file name is at most 255 bytes on the common file systems; the suffix takes up to ~40
_MAX_TARGET_BYTES = 200


def _temp_target(name: str) -> str:
    """The target part of a temporary name (a long name is shortened, made unique by its hash)."""
    if len(name.encode("utf-8", "surrogateescape")) <= _MAX_TARGET_BYTES:
        return name
    digest = hashlib.sha256(name.encode("utf-8", "surrogateescape")).hexdigest()[:16]
    return name[:64] + "~" + digest


def _temp_name(path: Path) -> Path:
    # hidden, in the same folder, unique per process and per call (threads writing the same target
    # do not share a temporary file); the pid tells a later process whether the writer is still alive
    return path.with_name(f".{_temp_target(path.name)}.{TEMP_MARK}.{os.getpid()}.{next(_counter)}.tmp")


def pid_alive(pid: int) -> bool:
    """Whether ``pid`` is a live process on this machine (a zombie counts as dead).

    Conservative: when it cannot tell (no permission to signal, Windows) it answers True, so a
    caller never removes a file a live process may still be writing.
    """
    if pid <= 0:
        return False
    if pid == os.getpid():
        return True
    if os.name == "nt":  # os.kill(pid, 0) would terminate the process there
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # EPERM: alive, owned by someone else
        return True
    try:  # killed but not yet reaped by its parent: its writes are over
        stat = Path(f"/proc/{pid}/stat").read_text(encoding="ascii", errors="replace")
        return stat.rsplit(")", 1)[-1].split()[0] != "Z"
    except (OSError, IndexError):
        return True


def remove_stale_temps(folder: str | os.PathLike[str], targets: Iterable[str] | None = None) -> list[Path]:
    """Remove the temporary files that killed omotion processes left in ``folder``.

    Only names made by :func:`atomic_path` whose pid is no longer a live process are removed
    (:func:`pid_alive`); a live writer's file is left alone, and so is any other file.

    Parameters
    ----------
    folder
        The folder to clean (not recursive).
    targets
        Only the leftovers of these target file names (default: of any target). The names of older
        omotion versions (``.<target>.<pid>.<n>.tmp``, without the mark) are recognised only for
        the targets given here.

    Returns
    -------
    list of Path
        The files removed.
    """
    want = None if targets is None else {_temp_target(t) for t in targets}
    removed: list[Path] = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for e in entries:
        if not e.name.startswith(".") or not e.name.endswith(".tmp"):
            continue
        m = _TEMP_RE.match(e.name)
        if m is None and want is not None:
            m = _LEGACY_RE.match(e.name)
        if m is None or (want is not None and m["target"] not in want):
            continue
        if pid_alive(int(m["pid"])):
            continue
        try:
            if not e.is_file(follow_symlinks=False):
                continue
            os.unlink(e.path)
        except OSError:
            continue
        removed.append(Path(e.path))
        log.info("removed %s, left by process %s that no longer runs", e.name, m["pid"])
    return removed


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it over ``path`` when the block succeeds.

    For writers that need a file name rather than an open file (``zipfile``, a subprocess, a
    plotting library). The block must create the temporary file.

    Parameters
    ----------
    path
        The target file. Its folder must exist.

    Yields
    ------
    Path
        The temporary file to write (hidden, in the target's folder).

    Raises
    ------
    FileNotFoundError
        The block did not create the temporary file (the target is left as it was).
    """
    target = Path(path)
    # a writer of the same target killed earlier left its temporary file: remove it now
    remove_stale_temps(target.parent, [target.name])
    tmp = _temp_name(target)
    try:
        yield tmp
        os.replace(tmp, target)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError) and exc.filename is None:
            exc.filename = str(target)  # a failed write (ENOSPC, EIO) names no file: name the output
        raise


@contextlib.contextmanager
def atomic_write(
    path: str | os.PathLike[str],
    mode: str = "wb",
    *,
    buffering: int = -1,
    encoding: str | None = None,
    newline: str | None = None,
) -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path`` for writing; rename it over ``path`` when the block succeeds.

    The file is closed before the rename. On any exception inside the block it is closed and removed,
    and the target is left as it was.

    Parameters
    ----------
    path
        The target file. Its folder must exist.
    mode
        ``"wb"`` (bytes) or ``"w"`` / ``"wt"`` (text).
    buffering, encoding, newline
        As for :func:`open` (``encoding`` and ``newline`` for text mode only).

    Yields
    ------
    IO
        The open temporary file.

    Raises
    ------
    ValueError
        ``mode`` is not a plain write mode.
    """
    if mode not in _WRITE_MODES:
        raise ValueError(f"atomic_write: mode must be one of {', '.join(_WRITE_MODES)}, got {mode!r}")
    with (
        atomic_path(path) as tmp,
        open(tmp, mode, buffering=buffering, encoding=encoding, newline=newline) as fh,
    ):
        yield fh


# --------------------------------------------------------------------------------------------------
# Durable on disk: fsync now, or off the session's path
# --------------------------------------------------------------------------------------------------


def fsync_folder(folder: str | os.PathLike[str]) -> None:
    """Make a rename or a new name in ``folder`` durable (a no-op where folders cannot be opened or
    synced: Windows, some network file systems).
    """
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


class DeferredSync:
    """The fsyncs of one session's finished files, run on one background thread of this process while
    the session goes on; :meth:`wait` returns once every one handed to it is done (and raises the
    first that failed). Made by :func:`deferred_sync`; a writer finds it with
    :func:`current_deferred_sync`.

    A file handed over is already complete and renamed to its final name (every byte is in the page
    cache: a process killed now loses nothing of it); what the thread adds is that it survives a
    power cut or a kernel crash: ``fsync`` of the file (through a duplicate of its descriptor, which
    the thread closes), then of its folder (the new name). Until :meth:`wait` has returned, nothing
    may say the file is durable: the session's ``run.json`` (what a rerun trusts) is written after.
    """

    def __init__(self) -> None:
        import queue

        self._todo: queue.SimpleQueue[tuple[int, Path] | None] = queue.SimpleQueue()
        self._cond = threading.Condition()
        self._pending = 0
        self._error: OSError | None = None
        self._raised = False  # the error was raised by a wait (every later wait raises it again)
        self._thread: threading.Thread | None = None
        #: files synced so far, and the seconds the thread spent in their fsyncs (file and folder)
        self.synced = 0
        self.sync_s = 0.0

    def submit(self, fd: int, path: Path) -> None:
        """Sync the file open at ``fd`` (this object owns it from now on: it is closed) and ``path``'s
        folder, on the thread.
        """
        with self._cond:
            self._pending += 1
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="omotion-fsync", daemon=True)
                self._thread.start()
        self._todo.put((fd, path))

    def _run(self) -> None:
        while True:
            job = self._todo.get()
            if job is None:
                return
            fd, path = job
            t0 = time.perf_counter()
            error = None
            try:
                os.fsync(fd)
            except OSError as exc:
                error = exc
                if exc.filename is None:
                    exc.filename = str(path)  # EIO names no file: name the output
            finally:
                os.close(fd)
            if error is None:
                fsync_folder(path.parent)
            with self._cond:
                self.sync_s += time.perf_counter() - t0
                self.synced += error is None
                self._pending -= 1
                if error is not None and self._error is None:
                    self._error = error
                self._cond.notify_all()

    def wait(self) -> None:
        """Return once every file handed over is durable; raise the first fsync error (``OSError``
        naming the file: the file is not known to be on disk).
        """
        with self._cond:
            while self._pending:
                self._cond.wait()
            if self._error is not None:
                self._raised = True
                raise self._error

    def close(self) -> None:
        """Wait for the files handed over (errors are left to :meth:`wait`) and end the thread."""
        with self._cond:
            while self._pending:
                self._cond.wait()
            thread, self._thread = self._thread, None
        if thread is not None:
            self._todo.put(None)
            thread.join()


#: The :class:`DeferredSync` of the session running in this thread (:func:`deferred_sync`), or None.
_DEFERRED: ContextVar[DeferredSync | None] = ContextVar("omotion_deferred_sync", default=None)


@contextlib.contextmanager
def deferred_sync() -> Iterator[DeferredSync]:
    """Within the block, the files a writer finishes in this thread are synced on a background thread
    (:meth:`DeferredSync.submit`, after their rename) instead of at once (before it); the block calls
    :meth:`DeferredSync.wait` before it records them as done. On leaving the block every sync handed
    over is finished (an error that no :meth:`~DeferredSync.wait` inside the block raised is raised
    here, unless the block is raising already).
    """
    d = DeferredSync()
    token = _DEFERRED.set(d)
    try:
        yield d
    except BaseException:
        d.close()
        raise
    else:
        d.close()
        if not d._raised:
            d.wait()
    finally:
        _DEFERRED.reset(token)


def current_deferred_sync() -> DeferredSync | None:
    """The :class:`DeferredSync` of the :func:`deferred_sync` block this thread is in, or None (then a
    writer syncs its file itself, before the rename).
    """
    return _DEFERRED.get()


# --------------------------------------------------------------------------------------------------
# An output is never an input
# --------------------------------------------------------------------------------------------------


def _existing(
    paths: Iterable[str | os.PathLike[str] | None],
) -> Iterator[tuple[str | os.PathLike[str], os.stat_result]]:
    """``(path, os.stat(path))`` of each path given (not None) that exists (a path that cannot be
    stat'ed, or is not a valid path, is skipped).
    """
    for p in paths:
        if p is None:
            continue
        try:
            st = os.stat(p)
        except (OSError, ValueError):
            continue
        yield p, st


def refuse_input_overwrite(
    inputs: Iterable[str | os.PathLike[str] | None], outputs: Iterable[str | os.PathLike[str] | None]
) -> None:
    """Raise :class:`~omotion.errors.InputOverwriteError` when an output is one of the inputs.

    The same file is found whatever the spelling: the same path, a relative against an absolute one,
    a symlink to the input (or the input a symlink to the output), a hard link (same device and
    inode). Every command calls this before any work, whatever ``--overwrite`` says: replacing the
    input destroys the only copy of the recording. ``None`` entries (an option not given) and paths
    that do not exist are skipped (an absent output cannot be an existing input).

    Raises
    ------
    InputOverwriteError
        Naming the output and the input it would replace.
    """
    ins = [(Path(p), (st.st_dev, st.st_ino)) for p, st in _existing(inputs)]
    for o, st in _existing(outputs):
        for p, ident in ins:
            if (st.st_dev, st.st_ino) != ident:
                continue
            how = "the same path"
            if os.path.islink(o) or os.path.islink(p):
                how = "a symbolic link"
            elif os.path.abspath(o) != os.path.abspath(p):
                how = "a hard link" if st.st_nlink > 1 else "the same file"
            raise InputOverwriteError(
                "output would overwrite an input",
                where=str(o),
                expected="an output path that is not one of the inputs (refused even with --overwrite)",
                found=f"output {o} is the input {p} ({how})",
            )


# --------------------------------------------------------------------------------------------------
# One run per output folder
# --------------------------------------------------------------------------------------------------

#: The lock file of an output folder (hidden; holds the holder's pid and command).
LOCK_NAME = ".omotion.lock"
# how long a refused run waits for the holder to write its pid into a lock file it just took
_HOLDER_WAIT_S = 2.0


def _try_lock(fd: int, wait: bool) -> bool:
    if fcntl is not None:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            return False
        return True
    import msvcrt  # Windows (untested): a lock on one byte far past the holder's text

    os.lseek(fd, 1 << 20, os.SEEK_SET)
    while True:
        try:
            msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)
            return True
        except OSError:
            if not wait:
                return False
            time.sleep(0.2)


def _holder_text(fd: int) -> str:
    if hasattr(os, "pread"):
        return os.pread(fd, 4096, 0).decode("utf-8", "replace")
    os.lseek(fd, 0, os.SEEK_SET)
    return os.read(fd, 4096).decode("utf-8", "replace")


def _describe_holder(text: str) -> dict[str, Any]:
    try:
        d = loads_json(text, where=LOCK_NAME, what="lock file")
    except OmotionError:
        return {}
    return d if isinstance(d, dict) else {}


def read_lock_holder(folder: str | os.PathLike[str]) -> dict[str, Any]:
    """What the lock file of ``folder`` says about its (last) holder: ``pid``, ``command``, ``host``,
    ``started``; empty when there is none. It does not tell whether the lock is held.
    """
    try:
        return _describe_holder((Path(folder) / LOCK_NAME).read_text(encoding="utf-8"))
    except OSError:
        return {}


def _same_file(fd: int, path: Path) -> bool:
    try:
        a, b = os.fstat(fd), os.stat(path)
    except OSError:
        return False
    return (a.st_dev, a.st_ino) == (b.st_dev, b.st_ino)


@contextlib.contextmanager
def folder_lock(folder: str | os.PathLike[str], *, command: str = "", wait: bool = False) -> Iterator[Path]:
    """Hold the lock of an output folder for the block: one omotion run writes into it at a time.

    The lock is ``flock(LOCK_EX)`` on ``<folder>/.omotion.lock``, which then holds the holder's pid,
    host, start time and command (JSON). The kernel releases it when the process ends, however it
    ends, so a lock file left by a killed run blocks nobody. On a normal exit the lock file is
    removed while still locked; a process that opened it meanwhile sees that its file is no longer
    the folder's lock file and starts again, so two processes never both believe they hold the lock.

    Parameters
    ----------
    folder
        The output folder (must exist).
    command
        The command line, written into the lock file for whoever is refused.
    wait
        False (the default): refuse at once when the lock is held. True: block until the holder
        is done.

    Yields
    ------
    Path
        The lock file.

    Raises
    ------
    FolderLockedError
        ``wait`` is False and another process holds the lock (the message names its pid and command).
    """
    path = Path(folder) / LOCK_NAME
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o644)
        try:
            if not _try_lock(fd, False):
                holder: dict[str, Any] = {}
                deadline = time.monotonic() + _HOLDER_WAIT_S
                # the holder writes its pid right after taking the lock: give it that moment
                while not holder.get("pid") and time.monotonic() < deadline and _same_file(fd, path):
                    holder = _describe_holder(_holder_text(fd))
                    if not holder.get("pid"):
                        time.sleep(0.01)
                if not _same_file(fd, path):  # released and removed meanwhile: try again
                    os.close(fd)
                    continue
                who = (
                    f"pid {holder['pid']}"
                    + (f" on {holder['host']}" if holder.get("host") else "")
                    + (f" since {holder['started']}" if holder.get("started") else "")
                    + (f" ({holder['command']})" if holder.get("command") else "")
                    if holder.get("pid")
                    else "a process that has not written its pid"
                )
                if not wait:
                    raise FolderLockedError(
                        "output folder is in use by another omotion run",
                        where=str(folder),
                        expected="no other run writing into it (wait for it to finish, or pass --wait)",
                        found=f"{LOCK_NAME} held by {who}",
                    )
                log.warning("%s is in use by %s: waiting for it to finish", folder, who)
                _try_lock(fd, True)
            if not _same_file(fd, path):  # we locked a file its holder had just removed
                os.close(fd)
                continue
        except BaseException:
            with contextlib.suppress(OSError):
                os.close(fd)
            raise
        break
    try:
        info = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "started": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "command": command,
        }
        os.ftruncate(fd, 0)
        os.lseek(fd, 0, os.SEEK_SET)
        os.write(fd, json.dumps(info).encode("utf-8"))
        yield path
    finally:
        # removed while still held (see above), then released by closing
        if os.name != "nt":
            with contextlib.suppress(OSError):
                os.unlink(path)
        os.close(fd)


# --------------------------------------------------------------------------------------------------
# Reading JSON safely
# --------------------------------------------------------------------------------------------------

#: Largest JSON file omotion reads, bytes (10 MiB). The largest it writes are a calibration.json
#: (5.6 kB for the 60 s demo; its size grows only with the rest and excluded spans, about 40 bytes
#: each, so 250,000 spans would be needed to reach the cap) and run.json (a few kB). At the cap, the
#: worst case for memory, a file of nothing but small numbers, builds ~100 MB of Python objects
#: (docs/decisions.md, "Typed calibration seams").
MAX_JSON_BYTES = 10 * 1024 * 1024
#: Deepest nesting of arrays and objects accepted (the files omotion writes nest at most 5 levels:
#: ``mag_choice.candidate.fitting`` rows); far below the recursion limit of the parser (~1000).
MAX_JSON_DEPTH = 64

_JSON_STRING = re.compile(rb'"[^"\\]*(?:\\.[^"\\]*)*"')
_NOT_BRACKET = bytes(sorted(set(range(256)) - set(b"[]{}")))
#: ``[`` and ``{`` to 2, ``]`` and ``}`` to 0: minus 1, the depth change of each bracket
_BRACKET_STEP = bytes.maketrans(b"[]{}", b"\x02\x00\x02\x00")


def json_depth(data: bytes) -> int:
    """The deepest nesting of arrays and objects in the JSON text ``data`` (brackets inside strings
    do not count), without parsing it: linear time, and memory of one copy of ``data``.
    """
    brackets = _JSON_STRING.sub(b"", data).translate(None, _NOT_BRACKET).translate(_BRACKET_STEP)
    if len(brackets) <= 1 << 16:  # a file omotion wrote (~100 brackets): no numpy import needed
        return max(accumulate(map(int.__sub__, brackets, repeat(1))), default=0)
    import numpy as np  # 4x faster on millions of brackets (3.1 s vs 12.3 s for 10 MiB, loaded machine)

    return int(np.cumsum(np.frombuffer(brackets, dtype=np.uint8).astype(np.int32) - 1).max())


def loads_json(
    data: str | bytes,
    *,
    where: str,
    what: str = "JSON file",
    error: type[OmotionError] = OmotionError,
    max_bytes: int = MAX_JSON_BYTES,
    max_depth: int = MAX_JSON_DEPTH,
    parse_int: Callable[[str], Any] | None = None,
) -> Any:
    """Parse JSON text, refusing before parsing a text larger than ``max_bytes`` or nested deeper
    than ``max_depth``.

    Parameters
    ----------
    data
        The text (str, or bytes in UTF-8).
    where
        The file it came from (the error's ``where``).
    what
        What the file is, in the messages (``"calibration file"``).
    error
        The :class:`~omotion.errors.OmotionError` subclass to raise (the caller's own).
    max_bytes, max_depth
        The caps (:data:`MAX_JSON_BYTES`, :data:`MAX_JSON_DEPTH`).
    parse_int
        As :func:`json.loads`'s.

    Raises
    ------
    OmotionError
        Of type ``error``: too large, too deep, not UTF-8, not JSON (with line and column), or a
        value the parser cannot hold (an integer over Python's 4,300-digit limit).
    """
    raw = data.encode("utf-8", "surrogatepass") if isinstance(data, str) else bytes(data)
    if len(raw) > max_bytes:
        raise error(
            f"{what} is too large to read",
            where=where,
            expected=f"at most {max_bytes:,} bytes ({max_bytes / 2**20:g} MiB)",
            found=f"{len(raw):,} bytes",
        )
    depth = json_depth(raw)
    if depth > max_depth:
        raise error(
            f"malformed {what}: nested deeper than {max_depth} levels",
            where=where,
            expected=f"JSON with at most {max_depth} levels of nested arrays and objects",
            found=f"{depth:,} levels",
        )
    try:
        return json.loads(raw if isinstance(data, bytes) else data, parse_int=parse_int)
    except json.JSONDecodeError as exc:
        raise error(
            f"malformed {what}: {exc.msg}", where=f"{where}:{exc.lineno}:{exc.colno}", expected="JSON"
        ) from exc
    except UnicodeDecodeError as exc:
        raise error(
            f"malformed {what}: not UTF-8 text", where=where, expected="JSON in UTF-8", found=str(exc)[:200]
        ) from exc
    except (ValueError, RecursionError) as exc:
        raise error(
            f"malformed {what}: a value JSON cannot hold",
            where=where,
            expected="JSON numbers of a float's range",
            found=str(exc)[:200],
        ) from exc


def read_json(
    path: str | os.PathLike[str],
    *,
    what: str = "JSON file",
    error: type[OmotionError] = OmotionError,
    max_bytes: int = MAX_JSON_BYTES,
    max_depth: int = MAX_JSON_DEPTH,
    parse_int: Callable[[str], Any] | None = None,
) -> Any:
    """Read and parse the JSON file at ``path`` (:func:`loads_json`); a file larger than ``max_bytes``
    is refused from its size, before it is read (and a pipe or device by reading at most
    ``max_bytes + 1`` bytes of it).

    Raises
    ------
    OmotionError
        Of type ``error``: the file cannot be read, or :func:`loads_json` refuses it.
    """
    p = Path(path)
    try:
        with p.open("rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            if size > max_bytes:
                raise error(
                    f"{what} is too large to read",
                    where=str(p),
                    expected=f"at most {max_bytes:,} bytes ({max_bytes / 2**20:g} MiB)",
                    found=f"{size:,} bytes",
                )
            raw = fh.read(max_bytes + 1)
    except OSError as exc:
        raise error(f"cannot read {what}: {exc.strerror or exc}", where=str(p)) from exc
    return loads_json(
        raw,
        where=str(p),
        what=what,
        error=error,
        max_bytes=max_bytes,
        max_depth=max_depth,
        parse_int=parse_int,
    )
