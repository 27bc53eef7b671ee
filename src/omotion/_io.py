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
"""

from __future__ import annotations

import contextlib
import itertools
import os
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

__all__ = ["atomic_path", "atomic_write"]

_WRITE_MODES = ("w", "wb", "wt")
_counter = itertools.count()


def _temp_name(path: Path) -> Path:
    # hidden, in the same folder, unique per process and per call (threads writing the same target
    # do not share a temporary file)
    return path.with_name(f".{path.name}.{os.getpid()}.{next(_counter)}.tmp")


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
    with atomic_path(path) as tmp, open(tmp, mode, buffering=buffering, encoding=encoding,
                                        newline=newline) as fh:
        yield fh
