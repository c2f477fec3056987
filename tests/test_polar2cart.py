"""CartesianPlan: bilinear polar → Cartesian against independent numpy computations, frames,
empty cells, bad input, motion compensation on a known-pose synthetic scene."""

from __future__ import annotations

import numpy as np
import pytest

import k2pi
from k2pi import CartesianPlan, InvalidInputError, PolarScan

V_15KMH = 15.0 / 3.6


def _grid_xy(width: int, cell: float, frame: str) -> tuple[np.ndarray, np.ndarray]:
    """Cell centres in the plan's frame, from the documented convention (docs/imaging.md)."""
    j, i = np.meshgrid(np.arange(width), np.arange(width))
    right = (j - (width - 1) / 2.0) * cell
    up = ((width - 1) / 2.0 - i) * cell
    if frame == "world":
        return right, up
    return up, -right  # vehicle: x forward = up, y left = −right


def _naive_bilinear(power: np.ndarray, az0_deg: float, step_deg: float, r0: float, dr: float, theta: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Bilinear in (azimuth, range) with 360° wrap, rows at az0 + a·step (CCW), float64."""
    n, bins = power.shape
    af = np.mod(np.degrees(theta) - az0_deg, 360.0) / step_deg
    a0 = np.floor(af).astype(int) % n
    a1 = (a0 + 1) % n
    wa = af - np.floor(af)
    gf = (r - r0) / dr
    ok = (gf >= 0) & (gf <= bins - 1)
    g0 = np.clip(np.floor(gf).astype(int), 0, bins - 2)
    wr = gf - g0
    p = power.astype(np.float64)
    lo = p[a0, g0] * (1 - wr) + p[a0, g0 + 1] * wr
    hi = p[a1, g0] * (1 - wr) + p[a1, g0 + 1] * wr
    out = lo * (1 - wa) + hi * wa
    return np.where(ok, out, np.nan)


def test_matches_numpy_reference_vehicle_and_world() -> None:
    rng = np.random.default_rng(1)
    n, bins = 360, 200
    power = rng.uniform(0, 50, (n, bins)).astype(np.float32)
    az = np.radians(np.arange(n, dtype=np.float64))
    rg = 3.0 + 0.25 * np.arange(bins)
    for frame, yaw in [("vehicle", 0.0), ("world", 0.7)]:
        pose = np.array([0.0, 0.0, yaw])
        plan = CartesianPlan(rg, az, 201, 0.5, frame=frame, frame_from_radar=pose)
        img = plan.apply(power)
        x, y = _grid_xy(201, 0.5, frame)
        theta = np.arctan2(y, x) - yaw
        ref = _naive_bilinear(power, 0.0, 1.0, 3.0, 0.25, theta, np.hypot(x, y))
        assert np.array_equal(np.isnan(img), np.isnan(ref))
        assert np.nanmax(np.abs(img - ref)) < 2e-3
        assert plan.valid_cells == int(np.isfinite(ref).sum())
        assert np.array_equal(plan.valid_mask(), np.isfinite(ref))


@pytest.mark.parametrize(
    "frame, yaw, centre, step_sign, symmetric",
    [
        ("world", 0.0, (0.0, 0.0), -1.0, True),  # the WORKLOADS layout: clockwise from north
        ("vehicle", 0.0, (0.0, 0.0), 1.0, True),
        ("world", np.radians(45.5), (0.0, 0.0), 1.0, True),  # yaw on a half degree
        ("world", 0.3, (0.0, 0.0), 1.0, False),  # rows not symmetric about the image axes
        ("world", 0.0, (0.7, -0.3), 1.0, False),  # radar off the grid centre
    ],
)
def test_symmetric_and_general_tables_match_numpy(frame, yaw, centre, step_sign, symmetric) -> None:
    """Even-sized grids: the centred geometries at rest take the mirror-symmetric quarter
    table, the others the general one; both against the float64 numpy bilinear."""
    rng = np.random.default_rng(2)
    n, bins, width, cell = 360, 160, 200, 0.45
    power = rng.uniform(0, 50, (n, bins)).astype(np.float32)
    theta0 = np.pi / 2 if step_sign < 0 else np.radians(0.5)
    az = theta0 + step_sign * np.radians(np.arange(n, dtype=np.float64))
    rg = 3.0 + 0.25 * np.arange(bins)
    pose = np.array([centre[0], centre[1], yaw])
    plan = CartesianPlan(rg, az, width, cell, frame=frame, frame_from_radar=pose)
    assert plan.symmetric is symmetric
    img = plan.apply(power)
    x, y = _grid_xy(width, cell, frame)
    x, y = x - centre[0], y - centre[1]
    c, s = np.cos(yaw), np.sin(yaw)
    xr, yr = c * x + s * y, -s * x + c * y
    # Row a sits at θ0 + step_sign·a°: its fractional row is step_sign·(θ − θ0) in degrees.
    ref = _naive_bilinear(
        power, step_sign * np.degrees(theta0), 1.0, 3.0, 0.25, step_sign * np.arctan2(yr, xr), np.hypot(xr, yr)
    )
    assert np.array_equal(np.isnan(img), np.isnan(ref))
    assert np.nanmax(np.abs(img - ref)) < 2e-3
    assert plan.valid_cells == int(np.isfinite(ref).sum())
    assert np.array_equal(plan.valid_mask(), np.isfinite(ref))


def test_out_buffer_and_fill() -> None:
    az = np.radians(np.arange(360.0))
    rg = 3.0 + 0.25 * np.arange(100)
    plan = CartesianPlan(rg, az, 64, 1.0, fill=-1.0)
    out = np.empty((64, 64), np.float32)
    res = plan.apply(np.ones((360, 100), np.float32), out=out)
    assert res is out
    assert set(np.unique(out)) <= {-1.0, 1.0} and (out == -1).any() and (out == 1).any()


def test_bad_input_names_the_problem() -> None:
    az = np.radians(np.arange(360.0))
    rg = 3.0 + 0.25 * np.arange(100)
    plan = CartesianPlan(rg, az, 32, 1.0)
    with pytest.raises(TypeError, match="power.*float32"):
        plan.apply(np.ones((360, 100), np.float64))
    with pytest.raises(ValueError, match=r"power.*\(360, 100\)"):
        plan.apply(np.ones((359, 100), np.float32))
    with pytest.raises(ValueError, match="C-contiguous"):
        plan.apply(np.ones((100, 360), np.float32).T)
    with pytest.raises(ValueError, match="out"):
        plan.apply(np.ones((360, 100), np.float32), out=np.empty((31, 32), np.float32))
    with pytest.raises(InvalidInputError, match="azimuth_rad"):
        CartesianPlan(rg, np.concatenate([az[:10], az[5:6]]), 32, 1.0)
    with pytest.raises(InvalidInputError, match="range_m"):
        CartesianPlan(rg[::-1].copy(), az, 32, 1.0)
    with pytest.raises(InvalidInputError, match="frame_from_radar"):
        CartesianPlan(rg, az, 32, 1.0, frame_from_radar=np.zeros((5, 3)))
    with pytest.raises(ValueError, match="frame"):
        CartesianPlan(rg, az, 32, 1.0, frame="north")
    with pytest.raises(InvalidInputError, match="cell_m"):
        CartesianPlan(rg, az, 32, 0.0)


def test_missing_azimuths_leave_an_empty_wedge() -> None:
    az = np.radians(np.arange(360.0))
    keep = np.ones(360, bool)
    keep[100:103] = False  # 3 rows lost: 99° → 103°
    rg = 3.0 + 0.25 * np.arange(100)
    plan = CartesianPlan(rg, az[keep], 101, 0.5)
    img = plan.apply(np.full((keep.sum(), 100), 7.0, np.float32))
    x, y = _grid_xy(101, 0.5, "vehicle")
    deg = np.mod(np.degrees(np.arctan2(y, x)), 360)
    r = np.hypot(x, y)
    inside = (r > 3.2) & (r < 27.5)
    assert np.all(np.isnan(img[inside & (deg > 99.05) & (deg < 102.95)]))
    ok = inside & ((deg < 98.9) | (deg > 103.1))
    assert np.allclose(img[ok], 7.0)


def test_polar_scan_validation() -> None:
    az = np.radians(np.arange(360.0))
    rg = 3.0 + 0.25 * np.arange(10)
    t = np.arange(360) / 360.0
    PolarScan(t, az, rg, np.zeros((360, 10), np.float32))
    with pytest.raises(InvalidInputError, match="backwards"):
        PolarScan(t[::-1].copy(), az, rg, np.zeros((360, 10), np.float32))
    with pytest.raises(TypeError, match="float32"):
        PolarScan(t, az, rg, np.zeros((360, 10), np.float64))
    with pytest.raises(ValueError, match="shape"):
        PolarScan(t, az, rg, np.zeros((360, 11), np.float32))
    with pytest.raises(InvalidInputError, match="non-finite"):
        p = np.zeros((360, 10), np.float32)
        p[3, 4] = np.nan
        PolarScan(t, az, rg, p)


# --- motion compensation on a known-pose scene ------------------------------------------------

def _scene() -> np.ndarray:
    """Point scatterers (x, y, amplitude²) in the world: posts and two walls along a road."""
    rng = np.random.default_rng(42)
    pts = [np.column_stack([rng.uniform(-60, 60, 60), rng.uniform(-60, 60, 60), rng.uniform(1, 10, 60)])]
    for y0 in (-12.0, 14.0):
        xs = np.arange(-50, 50, 0.3)
        pts.append(np.column_stack([xs, np.full_like(xs, y0), np.full_like(xs, 0.5)]))
    xs = np.arange(-20, 20, 0.3)
    pts.append(np.column_stack([np.full_like(xs, 35.0), xs, np.full_like(xs, 0.5)]))
    s = np.vstack(pts)
    return s[np.hypot(s[:, 0], s[:, 1]) > 4.0]


def _render(scene: np.ndarray, poses: np.ndarray, az: np.ndarray, rg: np.ndarray) -> np.ndarray:
    """Polar power (dB) seen from world_from_radar `poses` (one per azimuth): Gaussian beam
    (5° at 3 dB, two-way) × Gaussian range response (σ 0.4 m), incoherent sum + noise floor."""
    sigma_b = np.radians(5.0) / 2.3548
    out = np.empty((len(az), len(rg)), np.float32)
    for a, (pose, th) in enumerate(zip(poses, az)):
        dx, dy = scene[:, 0] - pose[0], scene[:, 1] - pose[1]
        c, s = np.cos(pose[2]), np.sin(pose[2])
        xr, yr = c * dx + s * dy, -s * dx + c * dy
        r = np.hypot(xr, yr)
        off = np.angle(np.exp(1j * (np.arctan2(yr, xr) - th)))
        sel = np.abs(off) < 4 * sigma_b
        g = scene[sel, 2] * np.exp(-0.5 * (off[sel] / sigma_b) ** 2) / (r[sel] / 10.0) ** 2
        prof = np.exp(-0.5 * ((rg[None, :] - r[sel, None]) / 0.4) ** 2)
        out[a] = 10 * np.log10(g @ prof + 1e-3)
    return out


def test_motion_compensation_at_15_kmh() -> None:
    n = 360
    az = np.radians(np.arange(n, dtype=np.float64))
    rg = 3.0 + 0.25 * np.arange(389)
    t = np.arange(n) / n  # 1 revolution per second
    yaw = 0.3
    moving = np.column_stack([V_15KMH * t * np.cos(yaw), V_15KMH * t * np.sin(yaw), np.full(n, yaw)])
    rest_pose = moving[n // 2].copy()
    scene = _scene()
    p_moving = _render(scene, moving, az, rg)
    p_rest = _render(scene, np.repeat(rest_pose[None], n, axis=0), az, rg)
    kw = dict(frame="world", centre_x_m=rest_pose[0], centre_y_m=rest_pose[1])
    rest = CartesianPlan(rg, az, 400, 0.25, frame_from_radar=rest_pose, **kw).apply(p_rest)
    comp = CartesianPlan(rg, az, 400, 0.25, frame_from_radar=np.ascontiguousarray(moving), **kw).apply(p_moving)
    unco = CartesianPlan(rg, az, 400, 0.25, frame_from_radar=rest_pose, **kw).apply(p_moving)

    def rel_err(img: np.ndarray) -> float:
        ok = np.isfinite(img) & np.isfinite(rest)
        a, b = 10 ** (img[ok] / 10), 10 ** (rest[ok] / 10)
        return float(np.linalg.norm(a - b) / np.linalg.norm(b))

    e_comp, e_unco = rel_err(comp), rel_err(unco)
    print(f"motion compensation at 15 km/h: relative linear-power error vs at rest {e_comp:.3f} (compensated) vs {e_unco:.3f} (uncompensated)")
    assert e_comp < 0.25 * e_unco
    assert e_unco > 0.5  # the uncompensated image really is wrong: ≈4 m of travel per revolution


# --- the same check on the simulator (k2pi.Simulator) -----------------------------------------

_SIM_SENSORS = """
[odometer]
rate_hz = 50.0
scale_error = 0.0
noise_m_per_sqrt_m = 0.001
tick_m = 0.001
[compass]
rate_hz = 10.0
bias_deg = 0.0
noise_std_deg = 0.05
disturbance_std_deg = 0.0
disturbance_length_m = 50.0
"""


def sim_spectra(cfg, beats: np.ndarray, speed_mps: float, az: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """An independent numpy range processor for the tests: Hann window, FFT of both ramps,
    each ramp's spectrum moved by the Doppler of a stationary scatterer (v_r = −v cos θ; up
    ramp at R + δ, down ramp at R − δ), linear mean of the two, dB, gate 3–100 m."""
    n = beats.shape[-1]
    w = 0.5 - 0.5 * np.cos(2 * np.pi * np.arange(n) / n)
    sp = np.fft.rfft(beats.astype(np.float64) * w, axis=-1)
    r = np.arange(sp.shape[-1]) * (cfg.sample_rate_hz / n) / cfg.beat_hz_per_m
    pu, pd = np.abs(sp[:, 0]) ** 2, np.abs(sp[:, 1]) ** 2
    d = cfg.doppler_hz_per_mps * (-speed_mps * np.cos(az)) / cfg.beat_hz_per_m
    pu = np.array([np.interp(r + d[a], r, pu[a]) for a in range(len(az))])
    pd = np.array([np.interp(r - d[a], r, pd[a]) for a in range(len(az))])
    g = (r >= 3) & (r <= 100)
    return r[g].copy(), np.ascontiguousarray(10 * np.log10(0.5 * (pu + pd)[:, g] + 1e-3), dtype=np.float32)


def _mc_scenario(stop_x_m: float | None) -> str:
    stop = "stops = [{ waypoint = 1, duration_s = 3.0 }]" if stop_x_m is not None else ""
    wx = 150.0 if stop_x_m is None else stop_x_m
    return f"""
[scenario]
name = "mc"
description = "posts and two buildings beside a straight road, 15 km/h"
[[clutter]]
area_m = [0, 0, 300, 200]
density_per_m2 = 0.2
sigma0_m2_per_m2 = 0.002
[[buildings]]
corners = [[120, 120], [180, 120], [180, 140], [120, 140]]
rcs_per_m = 2.0
height_m = 8
[[buildings]]
corners = [[100, 60], [130, 60], [130, 75], [100, 75]]
rcs_per_m = 2.0
height_m = 8
[[poles]]
positions = [[140, 90], [160, 112], [175, 85], [190, 100], [120, 105], [200, 80]]
rcs_m2 = 5.0
height_m = 2
[trajectory]
waypoints = [[110, 100], [{wx}, 100], [260, 100]]
speed_kmh = 15.0
accel_mps2 = 2.0
{stop}
""" + _SIM_SENSORS


def test_motion_compensation_on_the_simulator(tmp_path) -> None:
    """A revolution at 15 km/h, placed with dead-reckoned per-azimuth poses, puts the posts
    where the revolution taken at rest at its mid-point puts them; the uncompensated one
    misplaces them by up to ≈2 m."""
    move = tmp_path / "move.toml"
    move.write_text(_mc_scenario(None))
    sim = k2pi.Simulator(str(move), seed=1)
    dr = k2pi.DeadReckoner(0.0, (110.0, 100.0, 0.0))
    moving = None
    for rev in sim:
        dr.push_streams(
            np.ascontiguousarray(rev.odometer["t_s"]), np.ascontiguousarray(rev.odometer["distance_m"]),
            np.ascontiguousarray(rev.compass["t_s"]), np.ascontiguousarray(rev.compass["heading_rad"]),
        )
        if moving is not None:
            break  # the next revolution's messages cover the end of the moving one
        if rev.true_pose[180, 0] > 148.0 and np.ptp(rev.true_pose[:, 0]) > 4.0:
            moving = rev
    assert moving is not None
    # The rest scan: same scene and seed, the vehicle stopped exactly at that mid pose.
    mid = moving.true_pose[180]
    stop = tmp_path / "stop.toml"
    stop.write_text(_mc_scenario(float(mid[0])))
    rest = next(r for r in k2pi.Simulator(str(stop), seed=1) if np.ptp(r.true_pose[:, 0]) < 1e-9 and abs(r.true_pose[0, 0] - mid[0]) < 1e-6)
    cfg = sim.config
    rg, p_rest = sim_spectra(cfg, rest.beats, 0.0, rest.encoder_angle_rad)
    _, p_move = sim_spectra(cfg, moving.beats, 15 / 3.6, moving.encoder_angle_rad)
    az = np.ascontiguousarray(moving.encoder_angle_rad)
    poses_dr, _ = dr.poses_at(np.ascontiguousarray(moving.t_s))
    assert np.max(np.abs(poses_dr[:, :2] - moving.true_pose[:, :2])) < 0.05
    kw = dict(frame="world", centre_x_m=150.0, centre_y_m=100.0)
    img = {
        "rest": CartesianPlan(rg, np.ascontiguousarray(rest.encoder_angle_rad), 500, 0.2, frame_from_radar=np.ascontiguousarray(rest.true_pose[0]), **kw).apply(p_rest),
        "compensated": CartesianPlan(rg, az, 500, 0.2, frame_from_radar=np.ascontiguousarray(poses_dr), **kw).apply(p_move),
        "uncompensated": CartesianPlan(rg, az, 500, 0.2, frame_from_radar=np.ascontiguousarray(poses_dr[180]), **kw).apply(p_move),
    }
    from scipy.ndimage import gaussian_filter

    poles = np.array([[140, 90], [160, 112], [175, 85], [190, 100], [120, 105], [200, 80]], float)

    def pole_errors(im: np.ndarray) -> np.ndarray:
        lin = gaussian_filter(np.nan_to_num(10 ** (im / 10)), 1.0)
        errs = []
        for px, py in poles:
            r0, c0 = int(round(249.5 - (py - 100) / 0.2)), int(round((px - 150) / 0.2 + 249.5))
            win = lin[r0 - 15 : r0 + 16, c0 - 15 : c0 + 16]
            k = np.unravel_index(np.argmax(win), win.shape)
            x = 150 + (c0 - 15 + k[1] - 249.5) * 0.2
            y = 100 + (249.5 - (r0 - 15 + k[0])) * 0.2
            errs.append(np.hypot(x - px, y - py))
        return np.array(errs)

    e = {k: pole_errors(v) for k, v in img.items()}
    print("simulator, 15 km/h: post position error (m) " + ", ".join(f"{k} mean {v.mean():.2f} max {v.max():.2f}" for k, v in e.items()))
    assert e["rest"].max() < 0.3
    assert e["compensated"].max() < 0.5 and e["compensated"].mean() < 0.3
    assert e["uncompensated"].max() > 1.5 and e["uncompensated"].mean() > 3 * e["compensated"].mean()
