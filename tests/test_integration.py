"""Spatial integration: linear-power averaging with counts, and the speckle reduction (ENL)."""

from __future__ import annotations

import numpy as np
import pytest

from k2pi import InvalidInputError, PolarScan, SpatialIntegrator, integrate_scans
from k2pi.imaging import equivalent_number_of_looks

N_AZ, N_BINS = 360, 389
AZ = np.radians(np.arange(N_AZ, dtype=np.float64))
RG = 3.0 + 0.25 * np.arange(N_BINS)


def _speckle_scans(n: int, rho: float, seed: int, t0_step_s: float = 1.0) -> list[PolarScan]:
    """Homogeneous clutter: complex Gaussian field per polar cell, shared with correlation `rho`
    between scans (`rho = 0`: independent looks). Power in dB."""
    rng = np.random.default_rng(seed)
    cg = lambda: (rng.normal(size=(N_AZ, N_BINS)) + 1j * rng.normal(size=(N_AZ, N_BINS))) / np.sqrt(2)
    common = cg()
    scans = []
    for k in range(n):
        field = np.sqrt(rho) * common + np.sqrt(1 - rho) * cg()
        p_db = (10 * np.log10(np.abs(field) ** 2 + 1e-12)).astype(np.float32)
        t = k * t0_step_s + np.arange(N_AZ) / N_AZ
        scans.append(PolarScan(t, AZ, RG, p_db, {"source": "synthetic", "power_unit": "dB", "db_per_unit": 1.0}))
    return scans


def _enl_region(lin: np.ndarray, integ: SpatialIntegrator, centre: tuple[float, float]) -> float:
    j, i = np.meshgrid(np.arange(integ.width), np.arange(integ.height))
    cx, cy = integ.centre_m
    x = cx + (j - (integ.width - 1) / 2) * integ.cell_m
    y = cy + ((integ.height - 1) / 2 - i) * integ.cell_m
    region = np.hypot(x - centre[0], y - centre[1]) < 8.0
    return equivalent_number_of_looks(lin[region])


def test_enl_rises_by_the_number_of_independent_looks() -> None:
    # 10 scans 1 m apart (10 m of travel) with independent speckle: ENL × ≈10.
    scans = _speckle_scans(10, 0.0, seed=7)
    poses = lambda t: np.column_stack([np.asarray(t) * 1.0, np.zeros_like(t), np.zeros_like(t)])
    one = integrate_scans(scans, poses, width=400, cell_m=0.25, n_scans=1, centre_xy_m=(5.0, 0.0))
    ten = integrate_scans(scans, poses, width=400, cell_m=0.25, n_scans=10, centre_xy_m=(5.0, 0.0))
    c = (5.0, 30.0)  # 30 m to the side: inside every scan's footprint
    enl1 = _enl_region(one.mean_linear, one.integrator, c)
    enl10 = _enl_region(ten.mean_linear, ten.integrator, c)
    factor = enl10 / enl1
    print(f"ENL: 1 scan {enl1:.2f}, 10 scans {enl10:.2f}, factor {factor:.2f} (expected ≈10)")
    assert 8.0 < factor < 12.0
    assert ten.scans_used == 10 and ten.counts.max() == 10


def test_correlated_looks_give_fewer_effective_looks() -> None:
    # Same place, speckle amplitude correlation rho between scans: intensity correlation rho²,
    # effective looks N / (1 + (N − 1)·rho²).
    rho = np.sqrt(0.5)  # field power fraction 0.5 shared -> intensity correlation 0.25
    scans = _speckle_scans(10, 0.5, seed=9)
    still = lambda t: np.zeros((np.asarray(t).size, 3))
    one = integrate_scans(scans, still, width=400, cell_m=0.25, n_scans=1, centre_xy_m=(0.0, 0.0))
    ten = integrate_scans(scans, still, width=400, cell_m=0.25, n_scans=10, centre_xy_m=(0.0, 0.0))
    factor = _enl_region(ten.mean_linear, ten.integrator, (0.0, 30.0)) / _enl_region(one.mean_linear, one.integrator, (0.0, 30.0))
    expected = 10 / (1 + 9 * rho**4)
    assert abs(factor - expected) < 0.15 * expected, (factor, expected)


def test_distance_selection_and_counts() -> None:
    scans = _speckle_scans(12, 0.0, seed=1)
    poses = lambda t: np.column_stack([2.0 * np.asarray(t), np.zeros_like(t), np.zeros_like(t)])
    res = integrate_scans(scans, poses, width=128, cell_m=1.0, n_scans=None, distance_m=9.0)
    assert res.scans_used == 6  # 2 m per scan: 5 steps cover ≥ 9 m
    assert np.all(np.isnan(res.mean_db[res.counts == 0]))
    assert np.all(np.isfinite(res.mean_db[res.counts > 0]))


def test_mean_is_linear_average() -> None:
    integ = SpatialIntegrator(64, 1.0)
    plan = integ.plan(RG, AZ, np.zeros(3))
    integ.add(plan, np.full((N_AZ, N_BINS), 10.0, np.float32))
    integ.add(plan, np.full((N_AZ, N_BINS), 20.0, np.float32))
    ok = integ.counts() == 2
    assert ok.sum() > 100
    assert np.allclose(integ.mean_linear()[ok], 55.0, rtol=1e-4)
    assert np.allclose(integ.mean_db()[ok], 10 * np.log10(55.0), atol=1e-3)


def test_bad_input() -> None:
    integ = SpatialIntegrator(64, 1.0)
    other = SpatialIntegrator(32, 1.0)
    plan = other.plan(RG, AZ, np.zeros(3))
    with pytest.raises(InvalidInputError, match="different grid"):
        integ.add(plan, np.zeros((N_AZ, N_BINS), np.float32))
    with pytest.raises(ValueError, match="scale"):
        integ.add(integ.plan(RG, AZ, np.zeros(3)), np.zeros((N_AZ, N_BINS), np.float32), scale="log")
    scans = _speckle_scans(2, 0.0, seed=2)
    short = lambda t: (_ for _ in ()).throw(InvalidInputError("pose stream ends at 0.5 s")) if np.max(t) > 0.5 else np.zeros((np.size(t), 3))
    with pytest.raises(InvalidInputError, match="ends"):
        integrate_scans(scans, short, width=64, cell_m=1.0)
    with pytest.raises(InvalidInputError, match="no scans"):
        integrate_scans([], short)


def test_cli_image_on_a_recording(tmp_path) -> None:
    """A recording with range spectra, odometer and compass (synthetic scene, 15 km/h) goes
    through `k2pi image` to the three figures, the integration using dead reckoning."""
    pytest.importorskip("matplotlib")
    pytest.importorskip("mcap")
    import k2pi
    from k2pi.cli import main
    from test_polar2cart import V_15KMH, _render, _scene

    cfg = k2pi.RadarConfig()
    path = tmp_path / "run.mcap"
    scene = _scene()
    rg = 3.0 + 0.25 * np.arange(389)
    w = k2pi.RecordingWriter(path, cfg)
    heading = np.pi / 2  # east
    w.write_compass(0.0, heading)
    for rev in range(3):
        t = rev + np.arange(N_AZ) / N_AZ
        poses = np.column_stack([V_15KMH * t, np.zeros(N_AZ), np.zeros(N_AZ)])
        power = _render(scene, poses, AZ, rg)
        for a in range(N_AZ):
            w.write_range_spectrum(float(t[a]), float(AZ[a]), power[a], rev, a, 3.0, 0.25)
        for k in range(1, 21):
            tk = rev + k / 20
            w.write_odometer(tk, V_15KMH / 20)
            if k % 2 == 0:
                w.write_compass(tk, heading)
    w.close()
    out = tmp_path / "figs"
    assert main(["image", str(path), "--out", str(out), "--width", "256", "--cell-m", "0.4"]) == 0
    for name in ("ppi.png", "cartesian.png", "integrated.png"):
        assert (out / name).stat().st_size > 10_000


def test_enl_on_the_simulator(tmp_path) -> None:
    """Ten revolutions 1 m apart over a dense homogeneous clutter patch of the simulator,
    integrated with their true per-azimuth poses: the ENL of the patch rises ≈9× (measured
    9.08). The simulator's clutter also has a texture (exponential RCS per scatterer, fixed in
    the world) that no integration removes, 1/ENL ≈ 1/L + 1/ν, which is why the patch is dense
    (20 scatterers/m²); at 2/m² the factor falls to ≈3–4."""
    import k2pi
    from test_polar2cart import _SIM_SENSORS, sim_spectra

    scen = tmp_path / "enl.toml"
    scen.write_text(
        """
[scenario]
name = "enl"
description = "homogeneous clutter patch beside a slow straight drive"
[[clutter]]
area_m = [130, 118, 170, 157]
density_per_m2 = 20.0
sigma0_m2_per_m2 = 0.01
[trajectory]
waypoints = [[140, 100], [200, 100]]
speed_kmh = 3.6
accel_mps2 = 2.0
"""
        + _SIM_SENSORS
    )
    sim = k2pi.Simulator(str(scen), seed=3)
    scans, poses = [], []
    for rev in sim:
        speed = float(np.ptp(rev.true_pose[:, 0]))  # m per 1 s revolution
        rg, p = sim_spectra(sim.config, rev.beats, speed, rev.encoder_angle_rad)
        scans.append(PolarScan(rev.t_s.copy(), rev.encoder_angle_rad.copy(), rg, p, {"db_per_unit": 1.0}))
        poses.append(rev.true_pose.copy())
        if len(scans) == 11:
            break
    t_all = np.concatenate([s.t_s for s in scans])
    p_all = np.concatenate(poses)
    pose_fn = lambda t: np.column_stack([np.interp(t, t_all, p_all[:, k]) for k in range(3)])
    kw = dict(width=300, cell_m=0.25, centre_xy_m=(150.0, 130.0))
    one = integrate_scans(scans[1:], pose_fn, n_scans=1, **kw)
    ten = integrate_scans(scans[1:], pose_fn, n_scans=10, **kw)
    travelled = np.hypot(*(ten.track[-1, :2] - ten.track[0, :2]))
    j, i = np.meshgrid(np.arange(300), np.arange(300))
    x, y = 150 + (j - 149.5) * 0.25, 130 + (149.5 - i) * 0.25
    region = (x > 135) & (x < 165) & (y > 125) & (y < 150)

    def enl(res) -> float:
        # Remove the slow mean variation with range (1 m rings around the last pose) first.
        lin = res.mean_linear.astype(np.float64)
        rr = np.round(np.hypot(x - res.track[-1, 0], y - res.track[-1, 1])).astype(int)
        ring = np.bincount(rr[region], lin[region], minlength=rr.max() + 1) / np.maximum(np.bincount(rr[region], minlength=rr.max() + 1), 1)
        return equivalent_number_of_looks((lin / np.maximum(ring[rr], 1e-30))[region])

    e1, e10 = enl(one), enl(ten)
    print(f"simulator ENL: 1 scan {e1:.2f}, 10 scans over {travelled:.1f} m {e10:.2f}, factor {e10 / e1:.2f}")
    assert 8.5 < travelled < 10.5
    assert 6.0 < e10 / e1 < 11.0


def test_pose_stream_ending_before_the_scan_is_an_error() -> None:
    from k2pi import DeadReckoner

    scans = _speckle_scans(3, 0.0, seed=4)  # covers 0 .. 2.997 s
    dr = DeadReckoner(0.0, (0.0, 0.0, 0.0))
    dr.push_compass(0.0, 0.0)
    for k in range(1, 51):
        dr.push_odometer(k * 0.05, 0.05)  # ends at 2.5 s, inside the last scan
    with pytest.raises(InvalidInputError, match="outside the dead-reckoned span"):
        integrate_scans(scans, dr, width=64, cell_m=1.0)
    res = integrate_scans(scans[:2], dr, width=64, cell_m=1.0)  # the first two are covered
    assert res.scans_used == 2


def test_sliding_integrator_equals_the_last_scans_from_scratch() -> None:
    """k2pi.SlidingIntegrator (window 4) over 11 scans equals, after every push, a
    SpatialIntegrator of the same last 4 scans (counts exactly, means to f32 rounding)."""
    from k2pi import SlidingIntegrator

    scans = _speckle_scans(11, 0.0, seed=5)
    sliding = SlidingIntegrator(160, 0.5, window=4, centre_x_m=3.0)
    plans = []
    for k, s in enumerate(scans):
        pose = np.array([0.6 * k, 0.1 * k, 0.05 * k])
        plans.append(sliding.plan(s.range_m, s.azimuth_rad, pose))
        sliding.push(plans[-1], s.power)
        ref = SpatialIntegrator(160, 0.5, centre_x_m=3.0)
        for j in range(max(0, k - 3), k + 1):
            ref.add(plans[j], scans[j].power)
        assert sliding.scans == min(k + 1, 4)
        assert np.array_equal(sliding.counts(), ref.counts())
        a, b = sliding.mean_linear(), ref.mean_linear()
        assert np.array_equal(np.isnan(a), np.isnan(b))
        ok = ~np.isnan(b)
        assert np.max(np.abs(a[ok] - b[ok]) / b[ok]) < 1e-6
    with pytest.raises(ValueError):
        SlidingIntegrator(16, 1.0, window=0)
    with pytest.raises(ValueError):
        sliding.push(plans[0], scans[0].power, scale="decibel")
