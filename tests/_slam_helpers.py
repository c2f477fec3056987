"""Loads ``benches/peers/slam_inputs.py`` (the WORKLOADS generators) for the tests."""

from __future__ import annotations

import importlib.util
from pathlib import Path

_PATH = Path(__file__).resolve().parents[1] / "benches" / "peers" / "slam_inputs.py"
_spec = importlib.util.spec_from_file_location("slam_inputs", _PATH)
assert _spec is not None and _spec.loader is not None
slam_inputs = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(slam_inputs)
