"""Shared CLI helpers: error handling at the edge, JSON output, progress (the shared options are in
:mod:`omotion.cli.options`).
"""

from __future__ import annotations

import errno
import functools
import json
import os
import sys
from collections.abc import Callable
from typing import Any

import click

from ..errors import OmotionError

#: Exit code of a command stopped by Ctrl-C (SIGINT): 128 + 2, the shell's convention.
EXIT_INTERRUPTED = 130

#: What to do about an OS error, by errno (the path is named in the message).
_OS_HINTS: dict[int, tuple[str, str]] = {
    errno.EACCES: ("permission denied", "check the permissions, or choose another folder"),
    errno.EPERM: ("operation not permitted", "choose a folder you can write to (not /proc or /sys)"),
    errno.EROFS: ("read-only file system", "write the outputs to a writable folder (-o)"),
    errno.ENOSPC: ("no space left on the device", "free some space, or write the outputs elsewhere (-o)"),
    errno.EDQUOT: ("disk quota exceeded", "free some space, or write the outputs elsewhere (-o)"),
    errno.ENOTDIR: (
        "a part of the path is a file, not a folder",
        "choose an output path whose parent folders are folders",
    ),
    errno.EISDIR: ("is a folder", "give a file name, not a folder"),
    errno.ENOENT: ("no such file or folder", "check the path; create the parent folder if it is missing"),
    errno.EEXIST: ("exists", "remove it or choose another name"),
    errno.ELOOP: ("symbolic link loop", "fix or remove the link"),
    errno.ENAMETOOLONG: ("file name too long", "choose a shorter name or folder"),
    errno.EMFILE: ("too many open files", "raise the limit (ulimit -n) or process fewer files at once"),
    errno.EIO: ("input/output error", "check the disk or the device"),
}


class OmotionClickError(click.ClickException):
    """A library error at the CLI edge: exit code 1, the library's message."""

    exit_code = 1


class InterruptedClickError(click.ClickException):
    """Ctrl-C at the CLI edge: exit code 130 and what was left behind."""

    exit_code = EXIT_INTERRUPTED

    def __init__(self) -> None:
        super().__init__(
            "interrupted (Ctrl-C); any file being written was removed (every output is written under a "
            "temporary name and renamed when complete); outputs completed before the interruption are "
            "kept; run the command again to finish"
        )


def os_error_message(exc: OSError) -> str:
    """One line for an OS error: what happened, on which path, and what to do."""
    what, todo = _OS_HINTS.get(exc.errno or -1, (exc.strerror or type(exc).__name__, ""))
    if exc.errno == errno.EEXIST and exc.filename is not None and os.path.lexists(exc.filename):
        if os.path.islink(exc.filename) and not os.path.exists(exc.filename):
            what, todo = "a dangling or looping symbolic link", "fix or remove the link"
        elif not os.path.isdir(exc.filename):
            what, todo = "exists and is not a folder", "choose another output folder, or remove that file"
    paths = [str(p) for p in (exc.filename, exc.filename2) if p is not None]
    where = " -> ".join(paths)
    msg = f"{where}: {what}" if where else what
    if exc.errno is not None:
        msg += f" ({errno.errorcode.get(exc.errno, exc.errno)})"
    return msg + (f"; {todo}" if todo else "")


def handle_errors(fn: Callable) -> Callable:
    """Turn :class:`OmotionError` and :class:`OSError` into a clean ``Error: ...`` message and exit
    code 1, and Ctrl-C into exit code 130.
    """

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except OmotionError as exc:
            raise OmotionClickError(str(exc)) from exc
        except BrokenPipeError:
            raise  # the reader of stdout went away (| head): the group ends quietly
        except OSError as exc:
            raise OmotionClickError(os_error_message(exc)) from exc
        except KeyboardInterrupt as exc:
            raise InterruptedClickError() from exc

    return wrapper


# the shared options live in .options (one place); kept importable from here
from .options import json_option, overwrite_option  # noqa: E402, F401


def echo_json(obj: Any) -> None:
    """Print ``obj`` as indented JSON on stdout (numpy arrays and scalars as lists and numbers)."""
    click.echo(json.dumps(obj, indent=2, ensure_ascii=False, default=_json_default))


def _json_default(o: Any) -> Any:
    import numpy as np

    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def progress(iterable, *, label: str, length: int | None = None, quiet: bool = False):
    """A click progress bar on stderr (hidden when quiet or not a terminal)."""
    show = not quiet and sys.stderr.isatty()
    return click.progressbar(iterable, label=label, length=length, file=sys.stderr, hidden=not show)
