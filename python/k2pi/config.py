"""Loading configuration files.

One TOML file may hold a table per stage (``[radar]``, and the tables of later stages);
each stage validates its own table and rejects unknown keys by name.
"""

from __future__ import annotations

from pathlib import Path

from k2pi._core import RadarConfig
from k2pi.errors import InvalidInputError


def load_radar_config(path: str | Path | None) -> RadarConfig:
    """The ``[radar]`` table of the TOML file at ``path``; ``None`` gives the k2pi profile."""
    if path is None:
        return RadarConfig()
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise InvalidInputError(f"cannot read configuration file {p}: {exc}") from exc
    try:
        return RadarConfig.from_toml(text)
    except InvalidInputError as exc:
        raise InvalidInputError(f"{p}: {exc}") from exc
