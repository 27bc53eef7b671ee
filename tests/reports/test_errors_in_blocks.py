"""The BROAD errors in blocks (issue 15 item 1): reports.accuracy.errors_deg_in_blocks equals
conventions.orientation_errors_deg bit for bit for any block, and the report's differences and error
tables do not depend on the block (the same rows whatever ERRORS_BLOCK is).
"""

from __future__ import annotations

import numpy as np
import pytest

from omotion.conventions import orientation_errors_deg
from omotion.reports import accuracy


def _unit(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1)[:, None]


@pytest.mark.parametrize("block", [1, 7, 1237, 65536, 10**7])
def test_errors_in_blocks_equal_the_whole_computation(block):
    rng = np.random.default_rng(3)
    p, q = _unit(rng, 100_003), _unit(rng, 100_003)
    q[10:14] = np.nan  # unknown truth rows
    p[20] = [1.0, 0.0, 0.0, 0.0]
    q[20] = [1.0, 0.0, 0.0, 0.0]  # no error at all
    whole = orientation_errors_deg(p, q)
    got = accuracy.errors_deg_in_blocks(p, q, block=block)
    assert list(got) == list(whole)
    for k in whole:
        assert got[k].dtype == whole[k].dtype and got[k].tobytes() == whole[k].tobytes(), k
    assert np.isnan(got["total"][10:14]).all() and got["total"][20] == 0.0


def test_filter_differences_and_error_tables_do_not_depend_on_the_block(monkeypatch):
    from omotion.fusion import api
    from omotion.simulation import simulate

    rec = simulate("knee-flexion", duration_s=20.0, sample_rate_hz=100.0, seed=9)
    inputs = api.prepare_inputs(rec)
    oris = {n: api.run_filter(n, inputs) for n in ("paper", "madgwick")}
    runs = []
    for block in (10**9, 333):
        monkeypatch.setattr(accuracy, "ERRORS_BLOCK", block)
        diffs = accuracy.filter_differences(oris, "paper")
        tables = [accuracy.error_table(o, rec.truth) for o in oris.values()]
        series = accuracy.error_series(oris["paper"], rec.truth)
        runs.append((diffs, tables, {k: v.tobytes() for k, v in series.items()}))
    assert runs[0] == runs[1]
    assert runs[0][0] and runs[0][0][0].rows
