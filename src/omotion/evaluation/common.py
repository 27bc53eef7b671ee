"""What the benches share: which filters run."""

from __future__ import annotations

from collections.abc import Sequence

from ..fusion.base import canonical_names, registry


def default_filters() -> list[str]:
    """Every registered filter, sorted by name."""
    return sorted(registry())


def filter_names(filters: Sequence[str] | None) -> list[str]:
    """The filters a bench runs: ``filters`` under their registered names (a deprecated name warns),
    or every registered filter when None or empty.
    """
    return canonical_names(filters) if filters else default_filters()
