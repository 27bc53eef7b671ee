"""Package attributes imported on first use (PEP 562): one ``__getattr__`` / ``__dir__`` pair.

A package whose public names live in heavier modules (scipy, the fitting code, the report renderers)
lists them as ``name -> module`` and binds the two functions this module builds, so that importing the
package (or one light module of it) does not import them all.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any


def lazy_attributes(
    package: str, names: Mapping[str, str], eager: Callable[[], Any]
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """``(__getattr__, __dir__)`` for ``package``: ``names`` maps each lazy name to its module (absolute,
    or relative to ``package`` with a leading dot); ``eager`` is the package's ``globals``, listed by
    ``__dir__`` beside the lazy names. An unknown name raises AttributeError as Python's own does.
    """

    def __getattr__(name: str) -> Any:
        module = names.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        return getattr(importlib.import_module(module, package), name)

    def __dir__() -> list[str]:
        return sorted(set(eager()) | set(names))

    return __getattr__, __dir__
