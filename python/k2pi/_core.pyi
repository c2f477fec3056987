# Type stubs of the Rust extension k2pi._core (hand-written; one section per binding file).
from os import PathLike
from typing import Any

import numpy as np
import numpy.typing as npt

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

# --- sim.rs --------------------------------------------------------------------------
class Revolution:
    index: int
    t_s: npt.NDArray[np.float64]
    encoder_angle_rad: npt.NDArray[np.float64]
    beats: npt.NDArray[np.int16]
    true_pose: npt.NDArray[np.float64]
    odometer: np.ndarray[Any, np.dtype[np.void]]
    compass: np.ndarray[Any, np.dtype[np.void]]
    gps: np.ndarray[Any, np.dtype[np.void]]
    truth: np.ndarray[Any, np.dtype[np.void]]
    clipped_samples: int
    echoes: int

class Simulator:
    def __init__(
        self,
        scenario: str | PathLike[str] | None = "park",
        seed: int | None = 0,
        config: RadarConfig | None = None,
    ) -> None: ...
    def next_revolution(self) -> Revolution | None: ...
    def __iter__(self) -> Simulator: ...
    def __next__(self) -> Revolution: ...
    @property
    def duration_s(self) -> float: ...
    @property
    def revolutions(self) -> int: ...
    @property
    def config(self) -> RadarConfig: ...
    @property
    def scenario_name(self) -> str: ...
    @property
    def scenario_description(self) -> str: ...
    def scene_points(self) -> np.ndarray[Any, np.dtype[np.void]]: ...
    def walls(self) -> npt.NDArray[np.float64]: ...
    def frontend_gain(self, beat_hz: float) -> float: ...
    def point_amplitude_lsb(self, rcs_m2: float, range_m: float) -> float: ...
