"""k2pi: localization and mapping with a rotating FMCW ground radar.

The Rust core (``k2pi._core``) does the signal processing, imaging, scan matching and
filtering; this package adds configuration, recordings, the radar link, figures and the
``k2pi`` command line.
"""

from __future__ import annotations

from k2pi.errors import InvalidInputError, K2piError, NumericalError, RecordingError
from k2pi._core import (
    CartesianPlan,
    Correlator,
    DeadReckoner,
    FourierMellin,
    RadarConfig,
    RangeProcessor,
    Revolution,
    RigidMatch,
    RotationSearch,
    Simulator,
    SlidingIntegrator,
    SpatialIntegrator,
    TrajectoryEkf,
    TranslationMatch,
    UpdateOutcome,
    Window,
    __version__,
    rotate_image,
    simd_detected,
    simd_level,
    window_info,
)
from k2pi.imaging import PolarScan, integrate_scans, scan_from_revolution
from k2pi.recording import Recording, RecordingWriter

from k2pi._core import simd_env_error as _simd_env_error

# K2PI_SIMD caps the instruction set of the core's kernels (baseline, v3, v4); a value that
# is none of these is ignored, and saying so here keeps a typo from going unnoticed.
if (_simd_warning := _simd_env_error()) is not None:
    import warnings as _warnings

    _warnings.warn(_simd_warning, RuntimeWarning, stacklevel=2)

__all__ = [
    "__version__",
    "K2piError",
    "InvalidInputError",
    "NumericalError",
    "RecordingError",
    "RadarConfig",
    "Recording",
    "RecordingWriter",
    "Simulator",
    "Revolution",
    "PolarScan",
    "CartesianPlan",
    "DeadReckoner",
    "SlidingIntegrator",
    "SpatialIntegrator",
    "integrate_scans",
    "scan_from_revolution",
    "Correlator",
    "RotationSearch",
    "FourierMellin",
    "TranslationMatch",
    "RigidMatch",
    "rotate_image",
    "TrajectoryEkf",
    "UpdateOutcome",
    "RangeProcessor",
    "Window",
    "window_info",
    "simd_level",
    "simd_detected",
]
