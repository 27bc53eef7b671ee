"""Every QC finding kind emitted anywhere in omotion is in records.FINDING_KINDS (the one table)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import omotion
from omotion.ingest import open_recording
from omotion.ingest.raw_findings import ROW_REMOVED_KINDS, ROW_REPAIRED_KINDS
from omotion.records import FINDING_KINDS, FindingKind

SRC = Path(omotion.__file__).parent
# kind arguments that are variables, by (module, name): each holds a FindingKind value
# (raw_parse: the first bad field's kind; raw_findings: the collector's own key)
VARIABLE_KINDS = {
    ("ingest/raw_parse.py", "drop_kind"),
    ("ingest/raw_parse.py", "mag_bad"),
    ("ingest/raw_findings.py", "kind"),
    ("record/qc.py", "kind"),  # the recorder's own kinds, keys of KIND_WHAT (FindingKind constants)
}
GENERIC = {FindingKind.SKIPPED_ROW, FindingKind.REPAIRED_ROW}  # for readers without a precise kind


def _kind_args():
    """(module, node) of every kind argument: findings.add(KIND, ...), QCFinding(KIND, ...) or kind=KIND."""
    for p in sorted(SRC.rglob("*.py")):
        rel = p.relative_to(SRC).as_posix()
        for node in ast.walk(ast.parse(p.read_text(encoding="utf-8"))):
            if not isinstance(node, ast.Call):
                continue
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
            is_add = (
                name == "add" and isinstance(f, ast.Attribute) and "finding" in ast.unparse(f.value).lower()
            )
            if (is_add or name == "QCFinding") and node.args:
                yield rel, node.args[0]
            if name == "QCFinding":
                yield from ((rel, kw.value) for kw in node.keywords if kw.arg == "kind")


def test_every_emitted_kind_is_in_the_table():
    seen = 0
    for rel, a in _kind_args():
        seen += 1
        where = f"{rel}:{a.lineno}"
        if isinstance(a, ast.Attribute) and ast.unparse(a.value) == "FindingKind":
            assert getattr(FindingKind, a.attr) in FINDING_KINDS, where
        elif isinstance(a, ast.JoinedStr):  # the per-sensor saturation keys, renamed on build
            assert ast.unparse(a).startswith("f'{FindingKind.SATURATION}_"), where
        elif isinstance(a, ast.Name):
            assert (rel, a.id) in VARIABLE_KINDS, f"{where}: kind from variable {a.id!r}"
        else:
            pytest.fail(f"{where}: kind {ast.unparse(a)} is not a FindingKind constant")
    assert seen > 30  # the scan found the emit sites (raw reader, BROAD, Tyrex, MCAP reader, recover)


def test_every_table_kind_is_emitted_and_constants_match():
    names = {k: v for k, v in vars(FindingKind).items() if k.isupper()}
    assert set(names.values()) == set(FINDING_KINDS) and all(v == k.lower() for k, v in names.items())
    assert all(FINDING_KINDS[k].strip() for k in FINDING_KINDS)  # each has a meaning
    used = {a.attr for _, a in _kind_args() if isinstance(a, ast.Attribute)}
    text = "\n".join(p.read_text(encoding="utf-8") for p in SRC.rglob("*.py") if p.name != "records.py")
    for k, v in names.items():
        if v not in GENERIC:
            assert k in used or f"FindingKind.{k}" in text, f"{v} is in the table but never emitted"
    assert ROW_REMOVED_KINDS <= set(FINDING_KINDS) and ROW_REPAIRED_KINDS <= set(FINDING_KINDS)


def test_the_raw_variants_emit_only_table_kinds(tmp_path):
    from omotion.ingest.rawwrite import RawVariant, write_raw
    from omotion.simulation import VARIANT_SPECS, simulate

    rec = simulate("rest", duration_s=5.0, seed=1)
    kinds = set()
    for name, variant in VARIANT_SPECS.items():
        path = write_raw(rec, tmp_path / f"{name}.txt", RawVariant(**variant))
        kinds |= {f.kind for f in open_recording(path).qc.findings}
    assert kinds and kinds <= set(FINDING_KINDS), kinds - set(FINDING_KINDS)
    assert {"truncated_line", "time_wrap", "mag_lower_rate"} <= kinds
