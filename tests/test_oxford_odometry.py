"""Radar-only scan-to-scan odometry on the 11 real Oxford Radar RobotCar scans, against the
dataset's ground-truth radar odometry (``gt/radar_odometry.csv``).

The ground truth's direction and sign are established *in the test* from an independent
sensor, the GPS track of the same drive (``gps/gps.csv``, easting/northing, a right-handed
east–north frame with yaw counter-clockwise like k2pi's world frame): the 2249 GT rows are
chained under each of the four candidate conventions (row = older_from_newer or its inverse;
y/yaw as given or negated) and aligned to the GPS track; the convention with the smallest
residual is the one used, and it must win clearly. The radar images are built with
``k2pi.datasets`` (azimuth CCW from forward, converted from the clockwise Navtech encoder) and
``k2pi.CartesianPlan`` (``frame="vehicle"``); the matcher's result is a k2pi
``older_from_newer`` pose (x forward, y left, yaw CCW).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

import k2pi
from k2pi.evaluation import umeyama


def _read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    c, s = np.cos(a[2]), np.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2]])


def _inverse(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a[2]), np.sin(a[2])
    return np.array([-(c * a[0] + s * a[1]), -(-s * a[0] + c * a[1]), -a[2]])


CONVENTIONS = {
    # name: row (x, y, yaw) → k2pi older_from_newer, up to a fixed frame rotation that the
    # alignment to GPS absorbs (for the inverse rows, the vehicle x axis is the row's −x).
    "older_from_newer": lambda r: r,
    "older_from_newer, y/yaw negated": lambda r: np.array([r[0], -r[1], -r[2]]),
    "newer_from_older": lambda r: _inverse(r) * [-1, -1, 1],
    "newer_from_older, y/yaw negated": lambda r: _inverse(np.array([r[0], -r[1], -r[2]])) * [-1, -1, 1],
}


def _gps_residual(rows: list[dict[str, str]], gps: np.ndarray, convert) -> float:
    x = np.zeros(3)
    track = [x]
    for r in rows:
        x = _compose(x, convert(np.array([float(r["x"]), float(r["y"]), float(r["yaw"])])))
        track.append(x)
    track = np.array(track)
    t = np.array([float(rows[0]["destination_timestamp"])] + [float(r["source_timestamp"]) for r in rows])
    dst = np.stack([np.interp(t, gps[:, 0], gps[:, 1]), np.interp(t, gps[:, 0], gps[:, 2])], 1)
    rot, tr, _ = umeyama(track[:, :2], dst)
    res = track[:, :2] @ rot.T + tr - dst
    return float(np.sqrt(np.mean(np.sum(res**2, 1))))


@pytest.fixture(scope="module")
def oxford(shared_data: Path) -> Path:
    d = shared_data / "oxford-radar-robotcar-tiny"
    if not d.is_dir():
        pytest.skip(f"{d} not found")
    return d


def test_ground_truth_convention_from_gps(oxford: Path) -> None:
    rows = _read_csv(oxford / "gt" / "radar_odometry.csv")
    gps = np.array(
        [[float(r["timestamp"]), float(r["easting"]), float(r["northing"])] for r in _read_csv(oxford / "gps" / "gps.csv")]
    )
    res = {name: _gps_residual(rows, gps, f) for name, f in CONVENTIONS.items()}
    ranked = sorted(res, key=res.get)
    # Negating y/yaw without inverting (or vice versa) mirrors the 3 km track: ~240 m off.
    assert res[ranked[1]] < 5.0 and res[ranked[2]] > 100.0, res
    # Of the two that fit, the exact composition wins clearly.
    assert ranked[0] == "newer_from_older", res
    assert res[ranked[0]] < 0.8 * res[ranked[1]], res


def _gt_increment(rows_by_pair: dict, older: int, newer: int) -> np.ndarray:
    r = rows_by_pair[(older, newer)]
    return CONVENTIONS["newer_from_older"](np.array([float(r["x"]), float(r["y"]), float(r["yaw"])]))


def test_radar_only_odometry_on_eleven_scans(oxford: Path) -> None:
    from k2pi.datasets import load_oxford_folder

    scans = load_oxford_folder(oxford / "radar")
    assert len(scans) == 11
    names = sorted(int(p.stem) for p in (oxford / "radar").glob("*.png"))
    rows = {
        (int(r["destination_radar_timestamp"]), int(r["source_radar_timestamp"])): r
        for r in _read_csv(oxford / "gt" / "radar_odometry.csv")
    }
    width, cell_m = 512, 0.25
    plan = k2pi.CartesianPlan(scans[0].range_m, scans[0].azimuth_rad, width, cell_m, frame="vehicle")
    images = [np.ascontiguousarray(plan.apply(s.power)) for s in scans]
    matcher = k2pi.RotationSearch(width, width)
    candidates = list(np.deg2rad(np.arange(-2.0, 2.01, 0.5)))
    t_err, yaw_err = [], []
    for k in range(10):
        matcher.set_reference(images[k])
        m = matcher.match(images[k + 1], candidates)
        assert m.accepted, m
        (x, y, yaw), cov = m.reference_from_current(cell_m, layout="vehicle")
        g = _gt_increment(rows, names[k], names[k + 1])
        t_err.append(np.hypot(x - g[0], y - g[1]))
        yaw_err.append(abs(np.rad2deg(yaw - g[2])))
        assert np.all(np.linalg.eigvalsh(cov) > 0)
    print(f"Oxford scan-to-scan: mean translation error {np.mean(t_err):.3f} m, mean yaw error {np.mean(yaw_err):.3f} deg")
    assert np.mean(t_err) <= 0.10, t_err
    assert np.mean(yaw_err) <= 0.3, yaw_err
