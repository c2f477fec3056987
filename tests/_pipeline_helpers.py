"""Helpers for the pipeline tests: simulated drives, and bad recordings made from them
(written with the real k2pi.RecordingWriter, read back by k2pi process)."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Callable, Iterable, Iterator

import numpy as np

import k2pi

FIELDS = ("index", "t_s", "encoder_angle_rad", "beats", "true_pose", "odometer", "compass", "gps", "truth")


def copy_revolution(rev: Any, **changes: Any) -> SimpleNamespace:
    """A plain copy of a simulator Revolution with some fields replaced."""
    d = {f: getattr(rev, f) for f in FIELDS}
    d.update(changes)
    return SimpleNamespace(**d)


def revolutions(scenario: str = "park", seed: int = 0, duration_s: float | None = None) -> Iterator[Any]:
    sim = k2pi.Simulator(scenario, seed=seed)
    for rev in sim:
        if duration_s is not None and rev.t_s[0] >= duration_s:
            return
        yield rev


def write_recording(path: Path, revs: Iterable[Any], config: Any | None = None) -> Path:
    with k2pi.RecordingWriter(path, config or k2pi.RadarConfig(), source="test") as w:
        for r in revs:
            w.write_revolution(r)
    return path


def with_gaps(revs: Iterable[Any], drop: range, thin: dict[int, int]) -> Iterator[Any]:
    """Drops whole revolutions (``drop``) and keeps only the first ``thin[i]`` azimuths of
    revolution ``i`` (a recording gap inside it)."""
    for r in revs:
        if r.index in drop:
            continue
        if r.index in thin:
            k = thin[r.index]
            yield copy_revolution(r, t_s=r.t_s[:k], encoder_angle_rad=r.encoder_angle_rad[:k],
                                  beats=r.beats[:k], true_pose=r.true_pose[:k])
        else:
            yield r


def with_compass_jump(revs: Iterable[Any], t_jump_s: float, jump_deg: float) -> Iterator[Any]:
    """Every compass reading from ``t_jump_s`` on is off by ``jump_deg`` (a magnetic step)."""
    for r in revs:
        c = np.array(r.compass, copy=True)
        late = c["t_s"] >= t_jump_s
        c["heading_rad"][late] = (c["heading_rad"][late] + math.radians(jump_deg)) % (2 * math.pi)
        yield copy_revolution(r, compass=c)


def with_odometer_stop(revs: Iterable[Any], t_stop_s: float) -> Iterator[Any]:
    """No odometer message after ``t_stop_s`` (the vehicle keeps driving)."""
    for r in revs:
        o = np.asarray(r.odometer)
        yield copy_revolution(r, odometer=o[o["t_s"] < t_stop_s])


def with_dead_radar(revs: Iterable[Any], bad: set[int], value: int = 0) -> Iterator[Any]:
    """Revolutions in ``bad`` have constant beat samples (a dead front end): a flat image
    whose correlation has no peak."""
    for r in revs:
        if r.index in bad:
            yield copy_revolution(r, beats=np.full_like(r.beats, value))
        else:
            yield r


def map_revs(revs: Iterable[Any], fn: Callable[[Any], Any]) -> Iterator[Any]:
    for r in revs:
        yield fn(r)
