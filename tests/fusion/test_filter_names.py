"""The paper's filter is ``paper``; ``omotion`` stays an alias for one release, with a deprecation warning
(a DeprecationWarning in the library, a logged warning on the CLI); fuse()'s default is the CLI's.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from click.testing import CliRunner

from omotion.errors import OmotionDeprecationWarning
from omotion.fusion import api
from omotion.fusion.base import canonical_name, get_filter, registry
from omotion.simulation import simulate


@pytest.fixture(scope="module")
def rec():
    return simulate("rest", duration_s=10.0, seed=1)


def test_paper_is_registered_and_the_alias_is_not_listed():
    reg = registry()
    assert "paper" in reg and "omotion" not in reg
    with pytest.warns(OmotionDeprecationWarning, match="'omotion' is deprecated.*use 'paper'"):
        assert get_filter("omotion") is reg["paper"]
    assert issubclass(OmotionDeprecationWarning, DeprecationWarning)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert canonical_name("paper") == "paper"  # the new name never warns


def test_fuse_with_the_old_name_gives_the_paper_result(rec):
    new = api.fuse(rec, None, "paper")
    with pytest.warns(DeprecationWarning):
        old = api.fuse(rec, None, "omotion")
    assert old.filter == new.filter == "paper"
    np.testing.assert_array_equal(old.quat, new.quat)
    with pytest.warns(DeprecationWarning):
        both = api.fuse(rec, None, ["omotion", "ecompass"], params={"omotion": {"tilt_noise_deg": 3.0}})
    assert set(both) == {"paper", "ecompass"} and both["paper"].params["tilt_noise_deg"] == 3.0


def test_fuse_default_filter_is_the_commands_default(rec):
    assert api.default_filter() == ("smoother" if "smoother" in registry() else "paper")
    o = api.fuse(rec)
    assert o.filter == api.default_filter()


def test_cli_logs_the_deprecation(rec, tmp_path, caplog):
    from omotion.cli.main import cli
    from omotion.ingest import write_session

    s = write_session(rec, tmp_path / "s.mcap")
    res = CliRunner().invoke(
        cli,
        [
            "fuse",
            str(s),
            "--filter",
            "omotion",
            "--param",
            "omotion.tilt_noise_deg=3",
            "-o",
            str(tmp_path / "f.mcap"),
            "--json",
        ],
    )
    assert res.exit_code == 0, res.output
    # a logged warning (pytest's log capture holds it; on a terminal: "WARNING omotion: filter name ...")
    r = next(r for r in caplog.records if "deprecated" in r.getMessage())
    assert r.name == "omotion" and r.levelname == "WARNING"
    assert (
        r.getMessage() == "filter name 'omotion' is deprecated and will be removed in the next release; "
        "use 'paper'"
    )
    from omotion.mcap import read_fused

    fused = read_fused(tmp_path / "f.mcap")
    assert set(fused.orientations) == {"paper"}  # topic /orientation/paper
    assert fused.orientations["paper"].params["tilt_noise_deg"] == 3  # the old name's --param reached it


def test_a_config_folder_with_the_old_file_name_is_read_with_a_warning(tmp_path, monkeypatch):
    # $OMOTION_CONFIG_DIR made before the rename: fusion/omotion.toml must not be silently ignored
    (tmp_path / "fusion").mkdir()
    (tmp_path / "fusion" / "omotion.toml").write_text("tilt_noise_deg = 4.5\n")
    monkeypatch.setenv("OMOTION_CONFIG_DIR", str(tmp_path))
    with pytest.warns(OmotionDeprecationWarning, match="old file name; rename it fusion/paper.toml"):
        assert api.filter_params("paper").tilt_noise_deg == 4.5
    (tmp_path / "fusion" / "paper.toml").write_text("tilt_noise_deg = 2.5\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the new name wins, without a warning
        assert api.filter_params("paper").tilt_noise_deg == 2.5
