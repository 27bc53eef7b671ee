"""An installed wheel works like the checkout: default configs from package data, no source tree needed.

Approach (offline, and the same on CI, where ``make test`` builds the venv from pyproject.toml):

1. ``pip wheel --no-deps`` builds the wheel from this checkout. Build isolation stays on: pip installs the
   build requirements of pyproject.toml (setuptools>=77, wheel) from the package index it is configured
   with, the one ``make`` installs from (the test venv's own setuptools may be older than the build needs).
2. ``python -m venv --without-pip`` makes a fresh venv in tmp_path, and the running interpreter's pip
   installs the wheel into it (``pip --python <venv> install --no-deps``): the venv holds omotion and
   nothing else.
3. The dependencies (numpy, mcap, ...) come from the test venv: a ``.pth`` file in the fresh venv lists the
   test venv's site-packages. A path line of a ``.pth`` is appended to ``sys.path`` after the fresh venv's
   own site-packages (and that folder's own ``.pth`` files, such as the checkout's editable install, are
   not run), so ``omotion`` is imported from the wheel; the test asserts that ``omotion.__file__`` is in
   the fresh venv, so a shadowing copy would fail it rather than pass silently.
4. The demo (simulate -> ingest -> calibrate -> fuse -> report, then ``run``) runs with the venv's
   ``omotion`` script from a working folder with no source tree, ``PYTHONPATH`` and
   ``$OMOTION_CONFIG_DIR`` removed from the environment; the configs it finds must be the checkout's
   (same names and sha256), and ``$OMOTION_CONFIG_DIR`` must still override them.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from omotion.config import config_hashes, default_config_dir

REPO = Path(__file__).resolve().parents[1]


def _run(cmd, cwd: Path, env: dict[str, str], timeout: float = 600) -> subprocess.CompletedProcess:
    res = subprocess.run(
        [str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )
    assert res.returncode == 0, f"{cmd}\nstdout:\n{res.stdout}\nstderr:\n{res.stderr}"
    return res


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    if not (REPO / "pyproject.toml").is_file():
        pytest.skip("not run from a source checkout")
    tmp = tmp_path_factory.mktemp("install")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "OMOTION_CONFIG_DIR")}
    env.update(HOME=str(tmp), MPLCONFIGDIR=str(tmp / "mpl"), NUMBA_CACHE_DIR=str(tmp / "numba"))
    dist = tmp / "dist"
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", dist, REPO], tmp, env)
    (wheel,) = dist.glob("omotion-*.whl")
    venv = tmp / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", venv], tmp, env)
    py = venv / ("Scripts/python.exe" if os.name == "nt" else "bin/python")
    _run([sys.executable, "-m", "pip", "--python", py, "install", "--no-deps", "-q", wheel], tmp, env)
    site = Path(
        _run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], tmp, env).stdout.strip()
    )
    deps = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    (site / "zz_omotion_test_deps.pth").write_text("".join(f"{d}\n" for d in sorted(deps)))
    work = tmp / "work"  # no source tree here
    work.mkdir()
    return py, venv, work, env


@pytest.mark.slow
def test_wheel_imports_from_the_venv_and_finds_the_shipped_configs(installed):
    py, venv, work, env = installed
    out = _run(
        [
            py,
            "-c",
            "import json, omotion; from omotion.config import config_dir, config_hashes; "
            "print(json.dumps([omotion.__file__, str(config_dir()), config_hashes()]))",
        ],
        work,
        env,
    )
    file, cdir, hashes = json.loads(out.stdout)
    assert Path(file).resolve().is_relative_to(venv.resolve())
    assert Path(cdir).resolve().is_relative_to(venv.resolve())
    assert hashes == config_hashes() and "fusion/paper.toml" in hashes  # the checkout's configs, all
    assert default_config_dir() == REPO / "src" / "omotion" / "configs"  # one copy, in the package


@pytest.mark.slow
def test_config_dir_env_still_overrides_the_installed_defaults(installed, tmp_path):
    py, _, work, env = installed
    (tmp_path / "calibration.toml").write_text("[gate]\n")
    out = _run(
        [
            py,
            "-c",
            "from omotion.config import config_dir, config_hashes; "
            "print(config_dir()); print(sorted(config_hashes()))",
        ],
        work,
        {**env, "OMOTION_CONFIG_DIR": str(tmp_path)},
    )
    assert out.stdout.splitlines() == [str(tmp_path), "['calibration.toml']"]


@pytest.mark.slow
def test_demo_runs_from_the_installed_wheel(installed):
    py, venv, work, env = installed
    exe = py.with_name("omotion.exe" if os.name == "nt" else "omotion")
    steps = [
        ["simulate", "--motion", "knee-flexion", "--duration", "20", "--seed", "1", "-o", "raw"],
        ["simulate", "--motion", "figure8", "--seed", "1", "-o", "sweep"],
        ["ingest", "raw/SIM01-knee-flexion.txt", "sweep/SIM01-figure8.txt", "-o", "sessions"],
        [
            "calibrate",
            "sessions/SIM01-knee-flexion.mcap",
            "--sweep",
            "sessions/SIM01-figure8.mcap",
            "-o",
            "calibration.json",
        ],
        [
            "fuse",
            "sessions/SIM01-knee-flexion.mcap",
            "--calibration",
            "calibration.json",
            "--filter",
            "ecompass",
            "-o",
            "fused.mcap",
        ],
        ["report", "fused.mcap", "-o", "report.html"],
        [
            "run",
            "raw/SIM01-knee-flexion.txt",
            "--sweep",
            "sweep/SIM01-figure8.txt",
            "--filter",
            "ecompass",
            "--no-pdf",
            "-o",
            "run",
        ],
    ]
    for s in steps:
        _run([exe, *s], work, env)
    assert (work / "report.html").stat().st_size > 10_000
    man = json.loads((work / "run" / "run.json").read_text())
    assert man["status"] == "ok" and (work / "run" / "report.html").is_file()
