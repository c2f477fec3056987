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
# --- imaging.rs ----------------------------------------------------------------------

def check_polar_scan(
    t_s: npt.NDArray[np.float64],
    azimuth_rad: npt.NDArray[np.float64],
    range_m: npt.NDArray[np.float64],
    power: npt.NDArray[np.float32],
) -> None: ...
def equivalent_number_of_looks(linear_power: npt.NDArray[np.float32]) -> float: ...

class CartesianPlan:
    def __init__(
        self,
        range_m: npt.NDArray[np.float64],
        azimuth_rad: npt.NDArray[np.float64],
        width: int,
        cell_m: float,
        *,
        height: int | None = None,
        frame: str = "vehicle",
        centre_x_m: float = 0.0,
        centre_y_m: float = 0.0,
        frame_from_radar: npt.NDArray[np.float64] | None = None,
        gate_min_m: float | None = None,
        gate_max_m: float | None = None,
        max_azimuth_gap_rad: float | None = None,
        fill: float = ...,
    ) -> None: ...
    def apply(
        self, power: npt.NDArray[np.float32], out: npt.NDArray[np.float32] | None = None
    ) -> npt.NDArray[np.float32]: ...
    def valid_mask(self) -> npt.NDArray[np.bool_]: ...
    def cell_of(self, x_m: float, y_m: float) -> tuple[float, float]: ...
    @property
    def width(self) -> int: ...
    @property
    def height(self) -> int: ...
    @property
    def cell_m(self) -> float: ...
    @property
    def centre_m(self) -> tuple[float, float]: ...
    @property
    def frame(self) -> str: ...
    @property
    def polar_shape(self) -> tuple[int, int]: ...
    @property
    def valid_cells(self) -> int: ...
    @property
    def fill(self) -> float: ...

class DeadReckoner:
    def __init__(
        self,
        t0_s: float = 0.0,
        initial_pose: tuple[float, float, float] | None = None,
        initial_covariance: npt.NDArray[np.float64] | None = None,
        *,
        odometer_scale: float = 1.0,
        odometer_noise_frac: float = 0.01,
        odometer_noise_m: float = 0.002,
        compass_noise_rad: float = ...,
        compass_bias_rad: float = 0.0,
        compass_bias_std_rad: float = ...,
    ) -> None: ...
    def push_odometer(self, t_s: float, distance_m: float) -> None: ...
    def push_compass(self, t_s: float, heading_rad: float) -> None: ...
    def push_streams(
        self,
        odometer_t_s: npt.NDArray[np.float64],
        odometer_distance_m: npt.NDArray[np.float64],
        compass_t_s: npt.NDArray[np.float64],
        compass_heading_rad: npt.NDArray[np.float64],
    ) -> None: ...
    def pose_at(self, t_s: float) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]: ...
    def poses_at(
        self, t_s: npt.NDArray[np.float64]
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]: ...
    def history(
        self,
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]: ...
    @property
    def span_s(self) -> tuple[float, float]: ...
    def increments(
        self,
    ) -> tuple[
        npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]
    ]: ...

class SpatialIntegrator:
    def __init__(
        self, width: int, cell_m: float, *, height: int | None = None, centre_x_m: float = 0.0, centre_y_m: float = 0.0
    ) -> None: ...
    def plan(
        self,
        range_m: npt.NDArray[np.float64],
        azimuth_rad: npt.NDArray[np.float64],
        world_from_radar: npt.NDArray[np.float64],
        *,
        gate_min_m: float | None = None,
        gate_max_m: float | None = None,
        max_azimuth_gap_rad: float | None = None,
    ) -> CartesianPlan: ...
    def add(
        self, plan: CartesianPlan, power: npt.NDArray[np.float32], *, scale: str = "db", db_per_unit: float = 1.0
    ) -> None: ...
    def mean_linear(self) -> npt.NDArray[np.float32]: ...
    def mean_db(self) -> npt.NDArray[np.float32]: ...
    def counts(self) -> npt.NDArray[np.uint32]: ...
    def reset(self) -> None: ...
    def cell_of(self, x_m: float, y_m: float) -> tuple[float, float]: ...
    @property
    def scans(self) -> int: ...
    @property
    def width(self) -> int: ...
    @property
    def height(self) -> int: ...
    @property
    def cell_m(self) -> float: ...
    @property
    def centre_m(self) -> tuple[float, float]: ...
