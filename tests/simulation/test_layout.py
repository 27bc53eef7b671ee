"""The package layout: the pipeline stages never import the simulator or the benches.

``omotion.simulation`` reads no input and ``omotion.evaluation`` drives the stages to score them; a stage
that imported either would make the product depend on test machinery. Every module of the stage packages
is parsed (not imported: a function-level import counts as much as a top-level one) and every import
statement, absolute or relative, is resolved to the module it names.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import omotion

PKG = Path(omotion.__file__).resolve().parent
STAGES = ("ingest", "calibration", "fusion", "reports", "mcap")
FORBIDDEN = ("omotion.simulation", "omotion.evaluation")


def _module_name(path: Path, root: Path) -> str:
    rel = path.relative_to(root.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imported_modules(path: Path, root: Path = PKG) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import statement and ``import_module("...")`` call of the
    module at ``path`` inside the package folder ``root``.
    """
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    me = _module_name(path, root)
    package = me if path.name == "__init__.py" else me.rpartition(".")[0]
    out: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.append((node.lineno, mod))
            out += [(node.lineno, f"{mod}.{a.name}") for a in node.names]  # from omotion import simulation
        elif (
            isinstance(node, ast.Call)
            and getattr(node.func, "attr", getattr(node.func, "id", "")) == "import_module"
            and node.args
            and isinstance(node.args[0], ast.Constant)
        ):
            out.append((node.lineno, str(node.args[0].value)))
    return out


def _forbidden(name: str) -> bool:
    return any(name == f or name.startswith(f + ".") for f in FORBIDDEN)


def stage_modules() -> list[Path]:
    return sorted(p for s in STAGES if (PKG / s).is_dir() for p in (PKG / s).rglob("*.py"))


def test_the_resolver_sees_every_import_form(tmp_path):
    # the check must be able to fail: a fake stage module (in tmp) with each form of forbidden import
    src = (
        "from ..simulation import simulate\nfrom .. import evaluation\nimport omotion.simulation.motions\n"
        "def f():\n    import importlib\n    importlib.import_module('omotion.evaluation.speed')\n"
    )
    tree_path = tmp_path / "omotion" / "ingest" / "_layout_probe.py"
    tree_path.parent.mkdir(parents=True)
    tree_path.write_text(src)
    found = [m for _, m in imported_modules(tree_path, tmp_path / "omotion") if _forbidden(m)]
    assert {
        "omotion.simulation",
        "omotion.evaluation",
        "omotion.simulation.motions",
        "omotion.evaluation.speed",
    } <= set(found)


@pytest.mark.parametrize("stage", STAGES)
def test_stages_do_not_import_simulation_or_evaluation(stage):
    mods = [p for p in stage_modules() if p.relative_to(PKG).parts[0] == stage]
    if not mods:
        pytest.skip(f"no omotion.{stage} package in this tree")
    bad = [
        f"{p.relative_to(PKG.parent)}:{line} imports {m}"
        for p in mods
        for line, m in imported_modules(p)
        if _forbidden(m)
    ]
    assert not bad, "\n".join(bad)


def test_the_moved_modules_are_gone_from_the_stages():
    for old in ("ingest/simulator.py", "ingest/sim_motions.py", "ingest/sim_sensor.py", "fusion/bench.py"):
        assert not (PKG / old).exists(), old
