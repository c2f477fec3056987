# Type stubs of the Rust extension k2pi._core (hand-written; one section per binding file).
from typing import Any

__version__: str

# --- config.rs -----------------------------------------------------------------------
class RadarConfig:
    carrier_frequency_hz: float
    sweep_bandwidth_hz: float
    ramp_duration_s: float
    sample_rate_hz: float
    samples_per_ramp: int
    receiver: str
    transmit_power_dbm: float
    antenna_gain_db: float
    beamwidth_3db_deg: float
    azimuths_per_revolution: int
    rotation_rate_hz: float
    range_min_m: float
    range_max_m: float
    mount_height_m: float
    mount_x_m: float
    mount_y_m: float
    noise_figure_db: float
    adc_bits: int
    adc_noise_rms_lsb: float
    leakage_power_dbm: float
    def __init__(self, profile: str = "k2pi", **overrides: float | int | str) -> None: ...
    @staticmethod
    def from_toml(text: str) -> RadarConfig: ...
    def replace(self, **overrides: float | int | str) -> RadarConfig: ...
    def to_toml(self) -> str: ...
    def to_dict(self) -> dict[str, Any]: ...
    @staticmethod
    def keys() -> list[str]: ...
    @property
    def wavelength_m(self) -> float: ...
    @property
    def beat_hz_per_m(self) -> float: ...
    @property
    def doppler_hz_per_mps(self) -> float: ...
    @property
    def range_resolution_m(self) -> float: ...
    @property
    def max_unambiguous_range_m(self) -> float: ...
    @property
    def azimuth_dwell_s(self) -> float: ...
    @property
    def observation_window_s(self) -> float: ...
