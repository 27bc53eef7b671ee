"""The filter contract and registry shared by every orientation filter.

A filter is registered under a name with :func:`register`; its ``run`` callable takes the prepared
inputs and returns an :class:`~omotion.records.Orientation`::

    run(inputs: FusionInputs, params: <its frozen Params dataclass>) -> Orientation

``FusionInputs`` holds the recording's samples after calibration has been applied (gyro bias removed
when the calibration has one, magnetometer calibrated when given), so filters never see a
:class:`~omotion.records.Calibration` themselves. A filter's ``Params`` is a frozen dataclass whose
fields carry unit suffixes; ``params_from_dict`` rejects unknown keys (a typo never silently becomes a
default).

A filter renamed keeps its old name for one release as a deprecated alias (:func:`register_alias`):
:func:`canonical_name` maps it to the new name with a :class:`~omotion.errors.OmotionDeprecationWarning`
(a ``DeprecationWarning``; the CLI logs it as a warning), and :func:`registry` lists new names only.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..config import reject_unknown_keys
from ..errors import FusionError, OmotionDeprecationWarning
from ..records import Orientation


@dataclass(frozen=True)
class FusionInputs:
    """Inputs of one filter run, SI, sensor frame.

    ``time_ns`` (N,) int64; ``acc`` (N, 3) m/s²; ``gyr`` (N, 3) rad/s (bias-corrected where known);
    ``mag`` (N, 3) µT calibrated (NaN rows where no sample) or None; ``dt_s`` (N,) sample periods
    (``dt_s[0]`` = the median period); ``mag_field_ut`` / ``mag_dip_deg`` the session's reference
    field strength and dip angle when a calibration gives them; ``sample_delay_s`` the delay of the
    device's samples behind their timestamps when the device is known (s), else None.
    """

    time_ns: np.ndarray
    acc: np.ndarray
    gyr: np.ndarray
    mag: np.ndarray | None
    dt_s: np.ndarray
    sample_rate_hz: float
    mag_field_ut: float | None = None
    mag_dip_deg: float | None = None
    sample_delay_s: float | None = None


@dataclass(frozen=True)
class FilterSpec:
    """A registered filter.

    ``run(inputs, params) -> Orientation`` processes a whole recording. Filters with an online form
    also give ``run_online(inputs, params, state) -> (Orientation, state)`` and ``state_type``, their
    ``State``: a frozen dataclass with typed fields (arrays, numbers, never a dict or tuple of
    unnamed parts, as VQF's ``PyVQFState``), picklable, with a ``heading`` field (the first block
    decides whether the run has a heading). ``state=None`` starts from the filter's own
    initialisation; the returned state handed to the next call continues the run exactly, so a
    recording split into blocks anywhere, the state handed over, gives the same result as one run
    (checked by ``tests/fusion/test_contract.py``). The call never changes the state it is given (a
    block can be rerun from the same state). Offline filters (smoothers, batch-only libraries)
    leave both None.
    """

    name: str
    run: Callable[[FusionInputs, Any], Orientation]
    params_type: type
    description: str = ""
    needs_mag: bool = False
    run_online: Callable[[FusionInputs, Any, Any], tuple[Orientation, Any]] | None = None
    state_type: type | None = None
    #: the whole recording's references an online filter otherwise takes from its first block (the
    #: paper's field-norm reference): ``block_inputs(inputs)`` gives the inputs with them set, so that
    #: a run in blocks from them equals ``run(inputs)`` (``omotion.fusion.api.run_filter_blocks``)
    block_inputs: Callable[[FusionInputs], FusionInputs] | None = None
    #: an offline filter whose output stage can run in blocks: ``run_blocks(inputs, params, block)``
    #: yields consecutive blocks of ``block`` samples of ``run(inputs, params)``'s record (joined: the
    #: same bit for bit), so that its per-sample outputs are never held whole (the smoother's)
    run_blocks: Callable[[FusionInputs, Any, int], Iterator[Orientation]] | None = None


_REGISTRY: dict[str, FilterSpec] = {}
#: deprecated name -> registered name (kept for one release after a rename)
_ALIASES: dict[str, str] = {}


def register(spec: FilterSpec) -> FilterSpec:
    """Add ``spec`` to the filter registry under ``spec.name`` (replacing one of the same name); ``spec``."""
    _REGISTRY[spec.name] = spec
    return spec


def register_alias(alias: str, name: str) -> None:
    """Accept ``alias`` (a filter's old name) for ``name``, with a deprecation warning on every use."""
    if alias in _REGISTRY:
        raise FusionError("alias is a registered filter name", where=alias, expected="an unused name")
    _ALIASES[alias] = name


def canonical_name(name: str) -> str:
    """The registered name for ``name``: itself, or the new name of a deprecated alias (then an
    :class:`~omotion.errors.OmotionDeprecationWarning` says which to use).
    """
    from . import _load_builtin_filters

    _load_builtin_filters()
    new = _ALIASES.get(name)
    if new is None:
        return name
    warnings.warn(
        f"filter name {name!r} is deprecated and will be removed in the next release; use {new!r}",
        OmotionDeprecationWarning,
        stacklevel=3,
    )
    return new


def old_names(name: str) -> list[str]:
    """The deprecated aliases of filter ``name`` (its names before a rename), sorted."""
    return sorted(a for a, n in _ALIASES.items() if n == name)


def canonical_names(names: Iterable[str]) -> list[str]:
    """:func:`canonical_name` of each name, in order."""
    return [canonical_name(n) for n in names]


def registry() -> dict[str, FilterSpec]:
    """Every registered filter, name → :class:`FilterSpec` (the built-in filters loaded first); a copy."""
    from . import _load_builtin_filters

    _load_builtin_filters()
    return dict(_REGISTRY)


def get_filter(name: str) -> FilterSpec:
    """The spec of filter ``name`` (a deprecated alias is accepted with a warning)."""
    name = canonical_name(name)
    reg = registry()
    if name not in reg:
        raise FusionError(
            "unknown filter", where=name, expected=f"one of {', '.join(sorted(reg))}", found=repr(name)
        )
    return reg[name]


def params_from_dict(params_type: type, values: dict[str, Any] | None, *, where: str = "params") -> Any:
    """Build a frozen Params dataclass from a dict (TOML), rejecting unknown keys."""
    values = dict(values or {})
    reject_unknown_keys(
        values,
        (f.name for f in dataclasses.fields(params_type)),
        where=where,
        error=FusionError,
        noun="parameter",
    )
    return params_type(**values)
