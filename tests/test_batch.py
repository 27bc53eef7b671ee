"""The per-session pipeline and the study runner: a few small simulated sessions with one corrupt one,
on the process pool and on a Dask LocalCluster (same study.csv); rerun skip; failures recorded.
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import shutil
from pathlib import Path

import pytest

pytest.importorskip("omotion.fusion.api", reason="fusion stage not in the tree yet")

from omotion.batch import RunOptions, discover_sessions, run_session, run_study  # noqa: E402
from omotion.errors import BatchError, OutputExistsError  # noqa: E402
from omotion.ingest.rawwrite import write_raw  # noqa: E402
from omotion.simulation import save_truth, simulate  # noqa: E402

# the cheapest options: one filter, no PDF (the PDF engines are tested in tests/reports)
FAST = RunOptions(filters=("paper",), pdf=False)


def _study(root: Path) -> Path:
    study = root / "study"
    (study / "S01").mkdir(parents=True)
    (study / "S02").mkdir(parents=True)
    for i, (subj, motion, seed) in enumerate((("S01", "arm-raise", 1), ("S01", "arm-raise", 2))):
        rec = simulate(
            motion,
            duration_s=10.0,
            sample_rate_hz=50.0,
            seed=seed,
            subject=subj,
            session=f"{subj}-{motion}-{i}",
            start_time=f"2026-03-{10 + i:02d}T10:00:00+03:00",
        )
        p = write_raw(rec, study / subj / f"{subj}-{i}.txt")
        save_truth(rec, p)
    # a corrupt export: a header and no samples
    (study / "S02" / "S02-broken.txt").write_text(
        "# omotion_format: 1\n# session: broken\ntime_ms,acc_x\nnot,a,number\n", encoding="utf-8"
    )
    return study


@pytest.fixture(scope="module", autouse=True)
def frozen_configs(tmp_path_factory):
    """A private copy of configs/: the rerun key hashes the configs, and in a shared work tree someone may
    edit one between two runs of a test (which then, rightly, reruns the sessions). And a private device
    calibration store for the module-scoped runs (the conftest's per-test store is set after them:
    without this they would read and fill the user's store, whose calibration of a simulated serial
    changes the verdicts).
    """
    from omotion.config import config_dir

    d = tmp_path_factory.mktemp("configs") / "configs"
    if config_dir().is_dir():
        shutil.copytree(config_dir(), d)
    else:
        d.mkdir()
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("OMOTION_CONFIG_DIR", str(d))
        mp.setenv("OMOTION_CALIBRATION_STORE", str(d.parent / "calibration-store"))
        yield d


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    return _study(tmp_path_factory.mktemp("batch"))


def _rows(p: Path) -> list[list[str]]:
    lines = [ln for ln in p.read_text(encoding="utf-8").splitlines() if not ln.startswith("#")]
    return list(csv.reader(lines))


@pytest.fixture(scope="module")
def process_run(study, tmp_path_factory):
    out = tmp_path_factory.mktemp("out") / "process"
    return out, run_study(study, out, jobs=2, executor="process", options=FAST)


@pytest.mark.slow
def test_study_on_process_pool(study, process_run):
    out, res = process_run
    assert len(res.sessions) == 3
    assert res.n_ok == 2 and res.n_failed == 1
    bad = next(s for s in res.sessions if not s.ok)
    assert bad.input_name == "S02/S02-broken.txt"
    assert "S02-broken.txt" in bad.error and str(study) not in bad.error  # file name, no path
    for s in res.sessions:
        if s.ok:
            d = Path(s.out_dir)
            for a in ("session.mcap", "calibration.json", "fused.mcap", "report.html", "run.json"):
                assert (d / a).is_file(), a
    text = res.study_csv.read_text(encoding="utf-8")
    assert text.startswith("# omotion study table")
    assert "# sessions: 3 (2 ok, 1 failed)" in text
    rows = _rows(res.study_csv)
    assert rows[0][:7] == ["input", "subject", "session", "activity", "start_time", "status", "metric"]
    metrics = {(r[0], r[6]): r[7] for r in rows[1:]}
    assert float(metrics[("S01/S01-0.txt", "rom_roll_range")]) > 0
    assert int(metrics[("S01/S01-0.txt", "repetitions")]) >= 1
    assert ("S02/S02-broken.txt", "") in metrics  # the failure is a row, with its message
    html = res.study_html.read_text(encoding="utf-8")
    assert "S01 (2 sessions)" in html and "FAILED" in html and html.count("<svg") == 1
    assert str(out) not in html and str(study) not in html


@pytest.mark.slow
def test_rerun_skips_unchanged_sessions(study, process_run):
    out, res = process_run
    text = res.study_csv.read_text(encoding="utf-8")
    res2 = run_study(study, out, jobs=1, executor="process", options=FAST)
    assert res2.n_skipped == 2 and res2.n_failed == 1  # the failure is retried, and fails again
    assert res2.study_csv.read_text(encoding="utf-8") == text


@pytest.mark.slow
def test_dask_local_cluster_gives_the_same_study_csv(study, process_run, tmp_path):
    pytest.importorskip("dask.distributed", reason="dask.distributed not installed: dask executor skipped")
    _, res = process_run
    # one worker keeps the test fast; the code path is the same for any number of workers
    calls = []
    res3 = run_study(
        study,
        tmp_path / "dask",
        jobs=1,
        executor="dask",
        options=FAST,
        progress=lambda done, total, r: calls.append((done, total, r.input_name)),
    )
    assert res3.executor == "dask" and res3.n_ok == 2 and res3.n_skipped == 0
    assert [c[:2] for c in calls] == [(1, 3), (2, 3), (3, 3)]
    assert sorted(c[2] for c in calls) == ["S01/S01-0.txt", "S01/S01-1.txt", "S02/S02-broken.txt"]
    assert res3.study_csv.read_text(encoding="utf-8") == res.study_csv.read_text(encoding="utf-8")


def test_run_session_artifacts_rerun_and_changed_input(study, tmp_path, frozen_configs):
    src = tmp_path / "one.txt"
    shutil.copy(study / "S01" / "S01-0.txt", src)
    shutil.copy(study / "S01" / "S01-0.truth.npz", tmp_path / "one.truth.npz")
    out = tmp_path / "run"
    r = run_session(src, out, options=FAST)
    assert r.ok and not r.skipped
    man = json.loads((out / "run.json").read_text())
    assert man["key"] and man["status"] == "ok" and man["input"] == "one.txt"
    assert any(m[0] == "error_paper_total_rmse" for m in man["metrics"])  # truth sidecar used
    html = (out / "report.html").read_text()
    assert "Errors against truth" in html and str(tmp_path) not in html
    assert run_session(src, out, options=FAST).skipped
    # a changed config is a changed run: not skipped (and not silently replaced)
    cfg = frozen_configs / "reports.toml"
    before = cfg.read_text(encoding="utf-8") if cfg.is_file() else None
    cfg.write_text((before or "") + "\n# changed\n", encoding="utf-8")
    try:
        with pytest.raises(OutputExistsError, match="outputs exist from a different run"):
            run_session(src, out, options=FAST)
    finally:
        if before is None:
            cfg.unlink()
        else:
            cfg.write_text(before, encoding="utf-8")
    assert run_session(src, out, options=FAST).skipped  # the same configs again: up to date
    # a changed input is not skipped, and without overwrite it refuses to replace the outputs
    with src.open("a") as fh:
        fh.write("\n")
    with pytest.raises(OutputExistsError, match="outputs exist from a different run"):
        run_session(src, out, options=FAST)
    r3 = run_session(src, out, options=RunOptions(filters=("paper",), pdf=False, overwrite=True))
    assert r3.ok and not r3.skipped


def test_failures_are_recorded_in_batch_mode(tmp_path):
    r = run_session(tmp_path / "missing.txt", tmp_path / "o", options=FAST, raise_errors=False)
    assert r.status == "failed" and "input not found" in r.error
    with pytest.raises(BatchError, match="input not found"):
        run_session(tmp_path / "missing.txt", tmp_path / "o", options=FAST)


def test_study_errors(tmp_path):
    with pytest.raises(BatchError, match="study folder not found"):
        run_study(tmp_path / "nope", tmp_path / "o")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BatchError, match="no sessions in the study folder"):
        run_study(tmp_path / "empty", tmp_path / "o")
    (tmp_path / "empty" / "a.txt").write_text("x")
    with pytest.raises(BatchError, match="unknown executor"):
        run_study(tmp_path / "empty", tmp_path / "o", executor="spark")
    with pytest.raises(BatchError, match="invalid pdf_engine"):
        RunOptions(pdf_engine="word")


def test_discover_skips_outputs_and_sidecars(study, tmp_path):
    files = [p.relative_to(study).as_posix() for p in discover_sessions(study, exclude=[study / "out"])]
    assert files == ["S01/S01-0.txt", "S01/S01-1.txt", "S02/S02-broken.txt"]


@pytest.mark.slow
def test_locked_session_folder_and_changed_output_in_a_study(study, process_run, tmp_path):
    """A study over finished session folders: one folder locked by another process is a failed row that
    names its pid and is left untouched; a truncated output reruns that session only; a study folder
    in use refuses the whole batch.
    """
    from omotion._io import LOCK_NAME, folder_lock
    from omotion.errors import FolderLockedError

    src, _ = process_run
    out = tmp_path / "copy"
    shutil.copytree(src, out)  # run.json holds no paths: the copy is up to date as it is
    locked = out / "S01" / "S01-0"
    before = {p.name: p.read_bytes() for p in locked.iterdir()}
    fused = out / "S01" / "S01-1" / "fused.mcap"
    fused.write_bytes(fused.read_bytes()[:1000])
    with folder_lock(locked, command="omotion run S01-0.txt"):
        res = run_study(study, out, jobs=1, executor="process", options=FAST)
    by = {s.input_name: s for s in res.sessions}
    bad = by["S01/S01-0.txt"]
    assert bad.status == "failed" and "in use by another omotion run" in bad.error
    assert f"pid {os.getpid()}" in bad.error and "omotion run S01-0.txt" in bad.error
    assert {p.name: p.read_bytes() for p in locked.iterdir() if p.name != LOCK_NAME} == before
    assert by["S01/S01-1.txt"].ok and not by["S01/S01-1.txt"].skipped  # its truncated output: rerun
    man = json.loads((out / "S01" / "S01-1" / "run.json").read_text())
    assert hashlib.sha256(fused.read_bytes()).hexdigest() == man["outputs"]["fused.mcap"]
    res2 = run_study(study, out, jobs=1, executor="process", options=FAST)
    assert res2.n_skipped == 2 and res2.n_failed == 1  # both up to date now; the broken one fails again
    # the study folder itself in use: the batch is refused as a whole
    with (
        folder_lock(out, command="omotion batch study"),
        pytest.raises(
            FolderLockedError, match=rf"in use by another omotion run.*pid {os.getpid()}.*omotion batch study"
        ),
    ):
        run_study(study, out, jobs=1, executor="process", options=FAST)
