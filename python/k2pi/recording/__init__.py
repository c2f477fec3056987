"""k2pi recordings: MCAP files with documented channels (docs/recording.md).

:class:`RecordingWriter` streams a run to disk (chunked, flushed at least every second);
:class:`Recording` reads one back, robust to a crash (truncation) and to corruption.
"""

from __future__ import annotations

from k2pi.recording.format import (
    BeatFrame,
    Compass,
    COMPASS_DTYPE,
    ConfigMessage,
    Gps,
    GPS_DTYPE,
    GroundTruth,
    ODOMETER_DTYPE,
    Odometer,
    RadarPoses,
    RangeSpectrum,
    TRUTH_DTYPE,
    UnknownMessage,
)
from k2pi.recording.reader import (
    Entry,
    RecordedRevolution,
    Recording,
    RecordingProblem,
    RecordingSummary,
)
from k2pi.recording.writer import RecordingWriter

__all__ = [
    "Recording",
    "RecordingWriter",
    "RecordedRevolution",
    "RecordingProblem",
    "RecordingSummary",
    "Entry",
    "BeatFrame",
    "RangeSpectrum",
    "ConfigMessage",
    "Odometer",
    "Compass",
    "Gps",
    "GroundTruth",
    "RadarPoses",
    "UnknownMessage",
    "ODOMETER_DTYPE",
    "COMPASS_DTYPE",
    "GPS_DTYPE",
    "TRUTH_DTYPE",
]
