"""Every public parameter dataclass documents every field, with its unit (as gaitmap's docstring check).

The parameter classes are found, not listed: every frozen dataclass named ``*Params`` defined in a module
of the ``omotion`` package, plus the dataclasses they nest (``CalibrationParams.gate`` is a
``GateThresholds``), plus every filter's ``params_type`` in the :func:`omotion.fusion.base.registry`. For
each, the ``Parameters`` or ``Attributes`` section of the class docstring (numpy convention) is parsed
and its names compared with :func:`dataclasses.fields` both ways: an undocumented field fails, and so does
a documented name that is no longer a field. A field whose name carries a unit suffix (``_s``, ``_deg``,
``_ut``, ``_m_s2``, ...) must name that unit in its description.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import pkgutil
import re
import typing

import pytest

import omotion

# Section headers of a numpy docstring (a line, then a line of dashes).
_FIELD_SECTIONS = ("Parameters", "Attributes")

# Unit suffix of a field name -> what its description must contain (any one of them; regex).
# Longest suffixes first: ``_rad_s_sqrt_s`` must not be read as ``_s``.
_UNIT_SUFFIXES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("_sqrt_hz", ("√Hz", r"sqrt\(Hz\)")),
    ("_sqrt_s", ("√s", r"sqrt\(s\)")),
    ("_m_s2", ("m/s²", r"m/s\^2")),
    ("_mps2", ("m/s²", r"m/s\^2")),
    ("_ms2", ("m/s²", r"m/s\^2")),
    ("_rad_s", ("rad/s",)),
    ("_dps", ("°/s", "deg/s")),
    ("_deg", ("°", r"\bdeg", "degree")),
    ("_rad", (r"\brad\b", "radian")),
    ("_ut", ("µT", "μT", r"\buT\b")),
    ("_hz", (r"\bHz\b",)),
    ("_pct", ("%", "percent")),
    ("_m", (r"\bm\b", "metre", "meter")),
    ("_s", (r"\bs\b", "second")),
)


def _walk_modules() -> list[str]:
    names = [omotion.__name__]
    for info in pkgutil.walk_packages(omotion.__path__, prefix=f"{omotion.__name__}."):
        names.append(info.name)
    return names


def _is_public(name: str) -> bool:
    return not any(part.startswith("_") for part in name.split("."))


# Modules that failed to import during the walk: their own test fails, the other modules are still checked.
IMPORT_ERRORS: dict[str, str] = {}


def _params_classes() -> dict[str, type]:
    """Qualified name -> class, for every public ``*Params`` frozen dataclass and what it nests."""
    found: dict[str, type] = {}
    for modname in _walk_modules():
        try:
            mod = importlib.import_module(modname)
        except Exception as exc:  # noqa: BLE001 - reported by test_every_module_of_the_package_imports
            IMPORT_ERRORS[modname] = f"{type(exc).__name__}: {exc}"
            continue
        for name, obj in vars(mod).items():
            if (
                inspect.isclass(obj)
                and dataclasses.is_dataclass(obj)
                and obj.__module__ == modname
                and name.endswith("Params")
                and not name.startswith("_")
            ):
                found[f"{modname}.{name}"] = obj
    from omotion.fusion.base import registry

    for spec in registry().values():
        found.setdefault(f"{spec.params_type.__module__}.{spec.params_type.__qualname__}", spec.params_type)
    # Nested parameter dataclasses (CalibrationParams.gate: GateThresholds).
    todo = list(found.values())
    while todo:
        cls = todo.pop()
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            t = hints.get(f.name)
            if inspect.isclass(t) and dataclasses.is_dataclass(t):
                key = f"{t.__module__}.{t.__qualname__}"
                if key not in found:
                    found[key] = t
                    todo.append(t)
    return dict(sorted(found.items()))


def parse_documented_fields(doc: str | None) -> dict[str, str]:
    """Documented name -> its description, from the ``Parameters``/``Attributes`` sections of ``doc``.

    An entry is a line at the section's indentation, ``name``, ``name : type`` or ``a, b : type`` (one
    description for several names); its description is the text after the colon and the more-indented
    lines below it. A section ends at the next section header or the end of the docstring.
    """
    if not doc:
        return {}
    lines = inspect.cleandoc(doc).splitlines()
    out: dict[str, str] = {}
    i = 0
    while i < len(lines):
        is_header = (
            i + 1 < len(lines)
            and lines[i].strip() in _FIELD_SECTIONS
            and re.fullmatch(r"\s*-{3,}\s*", lines[i + 1]) is not None
        )
        if not is_header:
            i += 1
            continue
        i += 2
        names: list[str] = []
        while i < len(lines):
            line = lines[i]
            if i + 1 < len(lines) and re.fullmatch(r"\s*-{3,}\s*", lines[i + 1]) and line.strip():
                break  # next section
            if line and not line[0].isspace():
                head, _, rest = line.partition(" :")
                if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*(\s*,\s*[A-Za-z_][A-Za-z0-9_]*)*", head.strip()):
                    break  # prose after the section: not an entry
                names = [n.strip() for n in head.split(",")]
                for n in names:
                    out[n] = rest.strip()
            elif line.strip():
                for n in names:
                    out[n] = f"{out[n]} {line.strip()}".strip()
            i += 1
    return out


def _unit_patterns(field_name: str) -> tuple[str, tuple[str, ...]] | None:
    for suffix, patterns in _UNIT_SUFFIXES:
        if field_name.endswith(suffix):
            return suffix, patterns
    return None


PARAMS = _params_classes()


def test_every_module_of_the_package_imports() -> None:
    # A module the walk cannot import hides its parameter classes from this check.
    assert not IMPORT_ERRORS, f"modules that do not import: {IMPORT_ERRORS}"


def test_the_walk_finds_the_parameter_classes() -> None:
    # A floor, not a list: the walk must at least see the classes this test was written against.
    short = {k.rsplit(".", 1)[1] for k in PARAMS}
    for name in (
        "MadgwickParams",
        "MahonyParams",
        "ComplementaryParams",
        "SmootherParams",
        "EcompassParams",
        "VqfParams",
        "ImufusionParams",
        "SigmaModelParams",
        "PaperParams",
        "MagFitParams",
        "ConsistencyParams",
        "StoreParams",
        "RestParams",
        "AccFitParams",
        "CalibrationParams",
        "GateThresholds",
        "AnalysisParams",
    ):
        assert name in short, f"{name} not found by the module walk (found {sorted(short)})"


def test_every_registered_filter_has_a_covered_frozen_params_class() -> None:
    from omotion.fusion.base import registry

    specs = registry()
    assert specs, "the FilterSpec registry is empty"
    covered = set(PARAMS.values())
    for name, spec in specs.items():
        p = spec.params_type
        assert dataclasses.is_dataclass(p), f"filter {name!r}: params_type {p!r} is not a dataclass"
        assert p.__dataclass_params__.frozen, f"filter {name!r}: {p.__qualname__} is not frozen"
        assert _is_public(f"{p.__module__}.{p.__qualname__}"), f"filter {name!r}: {p.__qualname__} is private"
        assert p in covered, f"filter {name!r}: {p.__qualname__} is not covered by the docstring check"
        p()  # the defaults are valid


@pytest.mark.parametrize("qualname", list(PARAMS))
def test_every_field_is_documented_with_its_unit(qualname: str) -> None:
    cls = PARAMS[qualname]
    fields = [f.name for f in dataclasses.fields(cls)]
    documented = parse_documented_fields(cls.__doc__)
    missing = [n for n in fields if n not in documented]
    stale = [n for n in documented if n not in fields]
    assert not missing, f"{qualname}: fields not documented in its Parameters/Attributes section: {missing}"
    assert not stale, f"{qualname}: documented names that are not fields: {stale}"
    empty = [n for n in fields if not documented[n]]
    assert not empty, f"{qualname}: fields documented without a description: {empty}"
    no_unit = []
    for n in fields:
        unit = _unit_patterns(n)
        if unit is not None and not any(re.search(p, documented[n]) for p in unit[1]):
            no_unit.append(f"{n} (suffix {unit[0]}: expected one of {list(unit[1])})")
    assert not no_unit, f"{qualname}: unit not stated in the description: {no_unit}"


def test_the_parser_reads_both_entry_styles_and_sees_a_missing_field() -> None:
    doc = """Summary.

    Attributes
    ----------
    gain : β, the step (rad/s).
    a_s, b_s
        Two windows, s.
    c_deg : float
        An angle,
        degrees.

    Notes
    -----
    x : not a field
    """
    got = parse_documented_fields(doc)
    assert set(got) == {"gain", "a_s", "b_s", "c_deg"}
    assert got["c_deg"] == "float An angle, degrees."
    assert got["a_s"] == got["b_s"] == "Two windows, s."
    assert parse_documented_fields("No sections at all.") == {}
