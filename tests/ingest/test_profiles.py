"""Device profiles: the TOML configs, the built-in defaults, validation, unit factors."""

from __future__ import annotations

import pytest

from omotion.config import config_dir
from omotion.conventions import DEG, STANDARD_GRAVITY
from omotion.errors import ConfigError
from omotion.ingest import DeviceProfile, load_profile
from omotion.ingest.profiles import (
    BUILTIN_PROFILES,
    GENERIC_CSV,
    O_MOTION,
    available_profiles,
    profile_from_dict,
    unit_factor,
    with_overrides,
)


def test_toml_configs_match_builtin_defaults():
    assert (config_dir() / "devices" / "o-motion.toml").is_file()
    assert load_profile("o-motion") == O_MOTION
    assert load_profile("generic-csv") == GENERIC_CSV
    assert load_profile(None) == O_MOTION
    assert load_profile(config_dir() / "devices" / "generic-csv.toml") == GENERIC_CSV


def test_builtin_defaults_without_configs_folder(tmp_path, monkeypatch):
    monkeypatch.setenv("OMOTION_CONFIG_DIR", str(tmp_path))
    assert load_profile("o-motion") is BUILTIN_PROFILES["o-motion"]
    assert available_profiles() == ["generic-csv", "o-motion"]


def test_profile_from_path_and_unknown_name(tmp_path):
    p = tmp_path / "lab.toml"
    p.write_text(
        'name = "lab"\nnominal_rate_hz = 200\n[units]\nacc = "lsb"\nacc_lsb_per_g = 4096\n'
        '[columns]\nacc = ["AX", "AY", "AZ"]\n[time]\nstamp = "us"\n[ranges]\nacc_range_g = 8\n'
    )
    prof = load_profile(p)
    assert prof.name == "lab" and prof.acc_unit == "lsb" and prof.acc_lsb_per_g == 4096.0
    assert prof.acc_columns == ("AX", "AY", "AZ") and prof.time_columns == (("stamp", "us"),)
    assert prof.acc_range_g == 8.0 and prof.nominal_rate_hz == 200.0
    assert prof.gyr_unit == "dps"  # untouched fields keep the defaults
    with pytest.raises(
        ConfigError, match="unknown device profile; expected one of generic-csv, myon-aktos-t, o-motion"
    ):
        load_profile("no-such-device")
    with pytest.raises(ConfigError, match="device profile file not found"):
        load_profile(tmp_path / "missing.toml")


@pytest.mark.parametrize(
    "text, msg",
    [
        (
            'name = "x"\nnominal_rate = 100\n',
            r"unknown key\(s\) in device profile: nominal_rate; expected some of ",
        ),
        (
            'name = "x"\n[units]\nacc = "furlong"\n',
            "unknown acc_unit; expected one of g, m/s2, lsb, found 'furlong'",
        ),
        ('name = "x"\n[units]\naccel = "g"\n', r"unknown key\(s\) in \[units\]: accel; expected some of "),
        ('name = "x"\n[columns]\nacc = ["a", "b"]\n', "columns.acc must list three column names"),
        (
            'name = "x"\n[time]\nt = "hours"\n',
            "time column 't' has unknown kind; expected one of ms, s, us, counter_us32",
        ),
        ('name = "x"\n[ranges]\nacc_range_g = -2\n', "acc_range_g must be positive"),
        ('name = "x"\nmag_required = "yes"\n', "mag_required must be true or false"),
        ('description = "no name"\n', "device profile has no name"),
        ('name = "x"\nmax_bad_row_fraction = 2\n', r"max_bad_row_fraction must be in \[0, 1\]"),
    ],
)
def test_invalid_profiles(tmp_path, text, msg):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=msg):
        load_profile(p)


def test_unit_factors():
    assert unit_factor("acc", "g") == STANDARD_GRAVITY
    assert unit_factor("acc", "M/S2") == 1.0
    assert unit_factor("gyr", "dps") == DEG
    assert unit_factor("mag", "nT") == 1e-3
    assert unit_factor("mag", "mG") == pytest.approx(0.1)
    assert unit_factor("mag", "G") == 100.0
    assert unit_factor("acc", "lsb", 2048) == pytest.approx(STANDARD_GRAVITY / 2048)
    assert unit_factor("gyr", "lsb", 16.4) == pytest.approx(DEG / 16.4)
    with pytest.raises(ConfigError, match="gyr_unit is lsb but gyr_lsb_per_dps is not given"):
        unit_factor("gyr", "lsb")
    with pytest.raises(ConfigError, match="unknown mag_unit; expected one of uT, nT, mG, G, lsb, found 'kT'"):
        unit_factor("mag", "kT")


def test_with_overrides_validates():
    p = with_overrides(O_MOTION, acc_range_g=8.0)
    assert p.acc_range_g == 8.0 and O_MOTION.acc_range_g == 16.0
    with pytest.raises(ConfigError, match=r"unknown field\(s\) in device profile: acc_rang; expected some"):
        with_overrides(O_MOTION, acc_rang=8.0)
    with pytest.raises(ConfigError, match="rate_warn_fraction <= rate_error_fraction"):
        DeviceProfile(name="x", rate_warn_fraction=0.5, rate_error_fraction=0.1)


def test_profile_from_dict_roundtrip_of_builtin_fields():
    d = {
        "name": "o-motion",
        "description": O_MOTION.description,
        "nominal_rate_hz": 100.0,
        "units": {"acc": "g", "gyr": "dps", "mag": "uT"},
        "ranges": {"acc_range_g": 16.0, "gyr_range_dps": 2000.0, "mag_range_ut": 4900.0},
    }
    assert profile_from_dict(d) == O_MOTION
