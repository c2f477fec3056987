"""RadarConfig: defaults from spec/radar-model.md, TOML round trip, validation messages."""

from __future__ import annotations

import subprocess
import sys

import pytest

import k2pi
from k2pi.config import load_radar_config


def test_defaults_follow_the_spec():
    c = k2pi.RadarConfig()
    assert c.carrier_frequency_hz == 24e9
    assert c.samples_per_ramp == 512
    assert c.azimuths_per_revolution == 360
    assert c.range_min_m == 3.0 and c.range_max_m == 100.0
    # f_R = 2 S R / c with S = 150 MHz / 1 ms: about 1000.7 Hz per metre.
    assert c.beat_hz_per_m == pytest.approx(2 * 150e6 / 1e-3 / 299_792_458.0)
    assert c.range_resolution_m == pytest.approx(1.0, abs=1e-3)
    assert c.wavelength_m == pytest.approx(299_792_458.0 / 24e9)


def test_toml_round_trip(tmp_path):
    c = k2pi.RadarConfig(beamwidth_3db_deg=4.0, receiver="iq")
    p = tmp_path / "radar.toml"
    p.write_text(c.to_toml())
    assert load_radar_config(p) == c


@pytest.mark.parametrize(
    ("overrides", "needle"),
    [
        ({"beam_width": 3.0}, "beam_width"),
        ({"beamwidth_3db_deg": 120.0}, "[0.1, 90]"),
        ({"samples_per_ramp": 1024}, "ramp_duration_s"),
        ({"range_max_m": 400.0}, "unambiguous"),
        ({"receiver": "complex"}, "receiver"),
    ],
)
def test_bad_keys_are_named(overrides, needle):
    with pytest.raises(k2pi.InvalidInputError) as info:
        k2pi.RadarConfig(**overrides)
    assert needle in str(info.value)


def test_wrong_type_is_type_error():
    with pytest.raises(TypeError, match="carrier_frequency_hz"):
        k2pi.RadarConfig(carrier_frequency_hz="24 GHz")


def test_bad_toml_file_names_the_file(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[radar]\nsample_rate = 1\n")
    with pytest.raises(k2pi.InvalidInputError, match="bad.toml.*sample_rate"):
        load_radar_config(p)


def test_dump_config_cli_prints_loadable_toml():
    out = subprocess.run(
        [sys.executable, "-m", "k2pi.cli", "dump-config"], check=True, capture_output=True, text=True
    ).stdout
    assert k2pi.RadarConfig.from_toml(out) == k2pi.RadarConfig()
