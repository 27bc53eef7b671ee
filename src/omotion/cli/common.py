"""Shared CLI helpers: options, error handling at the edge, JSON output, progress."""

from __future__ import annotations

import functools
import json
import sys
from collections.abc import Callable
from typing import Any

import click

from ..errors import OmotionError


class OmotionClickError(click.ClickException):
    """A library error at the CLI edge: exit code 1, the library's message."""

    exit_code = 1


def handle_errors(fn: Callable) -> Callable:
    """Turn :class:`OmotionError` into a clean ``Error: ...`` message and exit code 1."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except OmotionError as exc:
            raise OmotionClickError(str(exc)) from exc

    return wrapper


overwrite_option = click.option("--overwrite", is_flag=True, help="Replace existing outputs.")
json_option = click.option("--json", "as_json", is_flag=True, help="Machine-readable JSON on stdout.")


def echo_json(obj: Any) -> None:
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
    return click.progressbar(iterable, label=label, length=length, file=sys.stderr,
                             hidden=not show)
