"""Memory of the smoother on a long session, measured in a subprocess (issue 15 item 1).

The child builds a 1-hour 100 Hz session (a sensor turning slowly about the vertical, with noise),
runs the smoother once on a short slice (kernels loaded) and then on the whole session with the
per-epoch records forced to a memory-mapped file (``SPILL_BYTES`` 0), and reports the RSS just before
the run and its peak (``VmHWM``). The bound (the run may add at most 1.4× the size of the arrays it
returns, plus 48 MB: 157 MB here) has headroom: measured 94 MB (1.2×); before the bounded passes
the same child measured 199 MB (2.5×: the per-epoch records, the passes' quaternions beside the
result's and the σ rule's copies all held at once), which fails it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

_CHILD = r"""
import json, sys
import numpy as np
from omotion.conventions import quat_conj, quat_from_euler, quat_rotate
from omotion.fusion import smoother
from omotion.fusion.base import FusionInputs
from omotion import _spill as spill

def status_mb(key):
    for line in open("/proc/self/status"):
        if line.startswith(key + ":"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(key)

n, fs = int(sys.argv[1]), 100.0
rng = np.random.default_rng(7)
t = np.arange(n) / fs
yaw = 0.5 * np.sin(2 * np.pi * t / 60.0)
q = quat_from_euler(np.zeros(n), np.zeros(n), yaw)
acc = quat_rotate(quat_conj(q), np.array([0.0, 0.0, 9.81])) + 0.02 * rng.standard_normal((n, 3))
mag = quat_rotate(quat_conj(q), np.array([0.0, 20.0, -40.0])) + 0.3 * rng.standard_normal((n, 3))
gyr = np.zeros((n, 3))
gyr[:, 2] = np.gradient(yaw, t)
gyr += 0.002 * rng.standard_normal((n, 3))
del q, yaw
inp = FusionInputs(time_ns=(t * 1e9).astype(np.int64), acc=acc, gyr=gyr, mag=mag,
                   dt_s=np.full(n, 1.0 / fs), sample_rate_hz=fs)
del t
smoother.run_smoother(FusionInputs(**{**inp.__dict__, **{k: getattr(inp, k)[:3000]
                      for k in ("time_ns", "acc", "gyr", "mag", "dt_s")}}))
spill.SPILL_BYTES = 0
before = status_mb("VmRSS")
o = smoother.run_smoother(inp)
peak = status_mb("VmHWM")
out = [o.quat, o.euler_deg, o.sigma_deg, o.cov_rad2, o.gyro_bias_rad_s, *o.flags.values(),
       *o.diagnostics.values()]
print(json.dumps({"before_mb": before, "peak_mb": peak, "output_mb": sum(a.nbytes for a in out) / 2**20}))
"""


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs /proc/self/status (Linux)")
def test_smoother_memory_on_a_one_hour_session_is_bounded():
    n = 360_000
    env = dict(os.environ)
    r = subprocess.run(
        [sys.executable, "-c", _CHILD, str(n)],
        capture_output=True,
        text=True,
        env=env,
        check=False,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    m = json.loads(r.stdout.strip().splitlines()[-1])
    added = m["peak_mb"] - m["before_mb"]
    bound = 1.4 * m["output_mb"] + 48.0
    print(
        f"smoother, {n} samples: RSS before {m['before_mb']:.0f} MB, peak {m['peak_mb']:.0f} MB, "
        f"run adds {added:.0f} MB, returned arrays {m['output_mb']:.0f} MB"
    )
    assert added <= bound, (
        f"the smoother's run added {added:.0f} MB of RSS for {n} samples; expected at most {bound:.0f} MB "
        f"(1.4x the {m['output_mb']:.0f} MB it returns + 48 MB): memory held beside the result grew"
    )
