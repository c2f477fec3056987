"""Scan-SLAM pipeline: configuration, geometry of the relative-pose measurement against the
simulator's truth, and a short end-to-end run (the full park evaluation is in
test_pipeline_park.py)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import k2pi
from k2pi.errors import InvalidInputError
from k2pi.pipeline import PipelineConfig, ScanSlam, compose, inverse, wrap

ROOT = Path(__file__).resolve().parents[1]


# ---- configuration -----------------------------------------------------------------


def test_config_round_trip_and_defaults() -> None:
    cfg = PipelineConfig()
    back = PipelineConfig.from_toml(cfg.to_toml())
    assert back == cfg
    assert set(cfg.to_dict()) == {"range", "imaging", "matching", "frames", "ekf", "output"}
    changed = cfg.with_overrides(matching={"method": "fourier_mellin"}, frames={"new_frame_distance_m": 20})
    assert changed.matching.method == "fourier_mellin"
    assert changed.frames.new_frame_distance_m == 20.0
    assert isinstance(changed.frames.new_frame_distance_m, float)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[matching]\nmetod = 'rotation'\n", "unknown key 'metod' in [matching]"),
        ("[matchin]\nmethod = 'rotation'\n", "unknown configuration table [matchin]"),
        ("[matching]\nmethod = 'icp'\n", "matching.method = 'icp' is not one of"),
        ("[imaging]\nwidth_px = 513\n", "must be even"),
        ("[imaging]\ncell_m = -1.0\n", "imaging.cell_m = -1.0 is out of range"),
        ("[imaging]\nintegrate_scans = 2.5\n", "must be an integer"),
        ("[ekf]\ncompass_update = 1\n", "must be true or false"),
        ("[frames]\nnew_frame_distance_m = 'far'\n", "must be a number"),
        ("[frames]\nnew_frame_distance_m = nan\n", "must be finite"),
        ("[ekf]\ncompass_offset_deg = 200.0\n", "ekf.compass_offset_deg = 200.0 is out of range"),
        ("[matching]\nnewton_yaw_variance_scale = 0.0\n", "matching.newton_yaw_variance_scale = 0.0 is out of range"),
        ("[frames\n", "not valid TOML"),
    ],
)
def test_config_errors_name_the_problem(text: str, message: str) -> None:
    with pytest.raises(InvalidInputError, match=message.replace("[", r"\[").replace("]", r"\]")):
        PipelineConfig.from_toml(text)


def test_config_ignores_the_radar_table() -> None:
    cfg = PipelineConfig.from_toml("[radar]\nbeamwidth_3db_deg = 4.0\n[ekf]\ncompass_update = true\n")
    assert cfg.ekf.compass_update is True


# ---- SE(2) helpers -----------------------------------------------------------------


def _mat(p: np.ndarray) -> np.ndarray:
    c, s = math.cos(p[2]), math.sin(p[2])
    return np.array([[c, -s, p[0]], [s, c, p[1]], [0, 0, 1.0]])


def test_compose_inverse_match_homogeneous_matrices() -> None:
    rng = np.random.default_rng(3)
    for _ in range(50):
        a = rng.normal(size=3) * [10, 10, 3]
        b = rng.normal(size=3) * [10, 10, 3]
        ab = compose(a, b)
        m = _mat(a) @ _mat(b)
        assert np.allclose(ab[:2], m[:2, 2])
        assert math.isclose(math.cos(ab[2]), m[0, 0], abs_tol=1e-12)
        assert math.isclose(math.sin(ab[2]), m[1, 0], abs_tol=1e-12)
        assert np.allclose(compose(a, inverse(a)), 0, atol=1e-12)


# ---- measurement geometry against the simulator's truth ------------------------------

PERFECT_SENSORS = {
    "scale_error = 0.01 ": "scale_error = 0.0 ",
    "noise_m_per_sqrt_m = 0.01": "noise_m_per_sqrt_m = 0.0",
    "tick_m = 0.005": "tick_m = 0.0001",
    "bias_deg = 1.5": "bias_deg = 0.0",
    "noise_std_deg = 0.5": "noise_std_deg = 0.0",
    "disturbance_std_deg = 2.0": "disturbance_std_deg = 0.0",
}


def perfect_park(tmp_path: Path, duration_s: float) -> Path:
    """The park scenario with ideal odometer and compass (so that any error left in a
    relative-pose measurement comes from the radar chain and the matcher)."""
    text = (ROOT / "crates/k2pi-core/scenarios/park.toml").read_text()
    for a, b in PERFECT_SENSORS.items():
        assert a in text, a
        text = text.replace(a, b)
    text = text.replace("[scenario]\n", f"[scenario]\nduration_s = {duration_s}\n", 1)
    p = tmp_path / "park_perfect.toml"
    p.write_text(text)
    return p


def test_relative_pose_measurements_match_the_true_relative_pose(tmp_path: Path) -> None:
    """Each accepted measurement frame_from_vehicle agrees with the truth (simulated scene,
    known poses); its sign and frame conventions are what the EKF expects."""
    sim = k2pi.Simulator(perfect_park(tmp_path, 26.0), seed=5)
    slam = ScanSlam(sim.config)
    frame_truth: dict[int, np.ndarray] = {}
    errs = []
    for rev in sim:
        r = slam.step(rev)
        assert r.true_pose is not None
        if r.new_frame is not None:
            frame_truth[r.new_frame] = r.true_pose
        for m in r.matches:
            if m["accepted"]:
                zt = compose(inverse(frame_truth[m["frame"]]), r.true_pose)
                e = np.array(m["z"]) - zt
                e[2] = wrap(e[2])
                errs.append(e)
                # The measured translation is not trivially zero.
                assert np.hypot(*zt[:2]) < 1.0 or np.hypot(*m["z"][:2]) > 0.5
    errs_a = np.array(errs)
    assert len(errs_a) >= 20
    assert np.sqrt(np.mean(errs_a[:, 0] ** 2 + errs_a[:, 1] ** 2)) < 0.08
    assert np.degrees(np.sqrt(np.mean(errs_a[:, 2] ** 2))) < 0.4
    assert len(slam.frames) >= 3


# ---- a short run end to end ----------------------------------------------------------


def test_short_park_run_beats_dead_reckoning_and_stays_consistent() -> None:
    from k2pi.cli.process import metrics

    sim = k2pi.Simulator("park", seed=23)
    slam = ScanSlam(sim.config)
    for rev in sim:
        if rev.t_s[0] >= 45.0:
            break
        slam.step(rev)
    m = metrics(slam)
    assert m is not None
    assert m["slam"]["ate"]["rmse_m"] < 1.0
    assert m["slam"]["ate"]["rmse_m"] < m["dead_reckoning"]["ate"]["rmse_m"]
    assert slam.counts.get("updates_accepted", 0) >= 40
    # One pose per revolution, the EKF covariance stays SPD.
    assert len(slam.results) == 45
    # The gauge-fixed NEES covers every pose after frame 0's revolution; each is the pose
    # relative to the gauge (the vehicle's pose at that revolution, a clone in the state) as
    # the filter held it then (the last one: the final state's).
    g = m["nees_gauge_fixed"]
    assert g is not None and g["n"] == 44 and g["gauge"].startswith("landmark frame 0")
    last = slam.results[-1]
    g0 = slam.gauge_index
    assert g0 is not None and g0 not in [f.index for f in slam.frames]
    assert np.allclose(last.gauge_relative, compose(inverse(np.array(slam.ekf.frame_pose(g0))), np.array(slam.ekf.vehicle_pose)), atol=1e-12)
    assert slam.ekf is not None and slam.ekf.is_positive_definite()
    gm = slam.global_map()
    assert np.isfinite(gm["mean_db"]).mean() > 0.2
    # The Rust mosaic against an independent scipy computation of the same map.
    ref_db, ref_cnt = _scipy_global_map(slam, gm)
    np.testing.assert_array_equal(gm["counts"], ref_cnt)
    assert ref_cnt.max() >= 3
    ok = ref_cnt > 0
    np.testing.assert_array_equal(np.isfinite(gm["mean_db"]), ok)
    np.testing.assert_allclose(gm["mean_db"][ok], ref_db[ok], atol=1e-4)
    # Bounded memory: the dead reckoner keeps only DR_HISTORY_S seconds of its one record per
    # sensor message (50 Hz odometer + 10 Hz compass), not the whole 45 s run.
    from k2pi.pipeline import DR_HISTORY_S

    t_hist = slam.dr.history()[0]
    assert slam.dr.span_s[1] - slam.dr.span_s[0] <= DR_HISTORY_S + 2.0
    assert len(t_hist) <= 60 * (DR_HISTORY_S + 2.0)


def _scipy_global_map(slam: ScanSlam, gm: dict) -> tuple[np.ndarray, np.ndarray]:
    """The global map by scipy's bilinear resampling (map_coordinates, order 1, constant 0)
    of each frame's linear power and valid mask at the map cells of ``gm``'s grid."""
    from scipy.ndimage import map_coordinates

    mean = gm["mean_db"]
    ny, nx = mean.shape
    cell = gm["cell_m"]
    x0, y_bottom = gm["origin_xy_m"]
    y1 = y_bottom + ny * cell
    acc = np.zeros((ny, nx))
    cnt = np.zeros((ny, nx), dtype=np.uint32)
    jj, ii = np.meshgrid(np.arange(nx), np.arange(ny))
    wx, wy = x0 + (jj + 0.5) * cell, y1 - (ii + 0.5) * cell
    ci = slam.config.imaging
    for f, fp in zip(slam.frames, slam.smoothed_frame_poses()):
        ifw = inverse(compose(fp, np.array([0.0, 0.0, -f.psi_rad])))
        c, s = math.cos(ifw[2]), math.sin(ifw[2])
        col = (ifw[0] + c * wx - s * wy) / ci.cell_m + (ci.width_px - 1) / 2.0
        row = (ci.width_px - 1) / 2.0 - (ifw[1] + s * wx + c * wy) / ci.cell_m
        img = f.image.astype(np.float64)
        lin = np.where(np.isfinite(img), 10.0 ** (img / 10.0), 0.0)
        vals = map_coordinates(lin, [row, col], order=1, mode="constant", cval=0.0)
        ok = map_coordinates(np.isfinite(img).astype(np.float64), [row, col], order=1,
                             mode="constant", cval=0.0) > 0.99
        acc[ok] += vals[ok]
        cnt[ok] += 1
    with np.errstate(invalid="ignore", divide="ignore"):
        db = np.where(cnt > 0, 10.0 * np.log10(acc / np.maximum(cnt, 1)), np.nan)
    return db, cnt


def test_scan_image_moved_keeps_the_image_and_changes_only_the_pose() -> None:
    """The pipeline re-registers each scan at the filter's pose (``ScanImage.moved``)."""
    sim = k2pi.Simulator("park", seed=3)
    slam = ScanSlam(sim.config)
    slam.step(next(iter(sim)))
    scan = slam._scans[-1]
    moved = scan.moved((1.0, -2.0, 0.3))
    assert moved.world_from_radar == pytest.approx((1.0, -2.0, 0.3))
    assert np.array_equal(moved.linear_power(), scan.linear_power())
    assert moved.valid_cells == scan.valid_cells > 0
    with pytest.raises((TypeError, ValueError)):
        scan.moved((1.0, 2.0))


def test_reported_covariance_adds_the_initial_yaw_error_as_a_rotation_about_the_start() -> None:
    """Without heading observations the filter runs in its initial yaw's frame; the reported
    covariance adds the initial compass error as a rotation about the start. Checked against
    sampling that rotation (independent computation of the same covariance)."""
    sim = k2pi.Simulator("park", seed=3)
    slam = ScanSlam(sim.config)
    slam.step(next(iter(sim)))
    assert slam.ekf is not None
    start = slam._start_xy.copy()
    pose = (start[0] + 120.0, start[1] - 50.0, 0.4)
    slam.ekf = k2pi.TrajectoryEkf(pose, np.diag([0.01, 0.02, 1e-6]))
    e = slam.config.ekf
    sig = math.radians(math.hypot(e.compass_bias_std_deg, e.initial_yaw_std_deg))
    got = slam._reported_covariance()
    rng = np.random.default_rng(0)
    phi = rng.normal(0.0, sig, 400_000)
    d = np.array(pose[:2]) - start
    c, s = np.cos(phi), np.sin(phi)
    moved = np.stack([c * d[0] - s * d[1] - d[0], s * d[0] + c * d[1] - d[1], phi], axis=1)
    want = np.diag([0.01, 0.02, 1e-6]) + np.cov(moved.T)
    assert np.allclose(got, want, rtol=0.02, atol=1e-4)
    # The rotation dominates far from the start: σ_y ≈ 120 m · σ_φ.
    assert math.sqrt(got[1, 1]) == pytest.approx(math.hypot(0.1414, 120 * sig), rel=0.02)


def test_compass_offset_turns_every_heading_by_that_angle() -> None:
    """``ekf.compass_offset_deg = δ`` (declination, mounting) adds δ to every heading: the
    start's yaw is δ less (yaw is counter-clockwise, heading clockwise) and dead reckoning is
    the same path turned by −δ about the start, from the same readings."""
    delta_deg = 3.0
    runs = []
    for offset in (0.0, delta_deg):
        sim = k2pi.Simulator("park", seed=3)
        slam = ScanSlam(sim.config, PipelineConfig().with_overrides(ekf={"compass_offset_deg": offset}))
        for rev, _ in zip(sim, range(4)):
            slam.step(rev)
        runs.append((slam._start_xy.copy(), np.array([r.dead_reckoning for r in slam.results]), slam.results[0].pose))
    (start, dr0, first0), (start_off, dr1, first1) = runs
    assert np.array_equal(start, start_off)
    d = -math.radians(delta_deg)
    # The filter starts from the same reading (its first revolution has nothing to match yet).
    assert abs(wrap(first1[2] - first0[2] - d)) < 1e-9
    assert np.abs(wrap(dr1[:, 2] - dr0[:, 2] - d)).max() < 1e-9
    rel = dr0[:, :2] - start
    turned = start + rel @ np.array([[math.cos(d), math.sin(d)], [-math.sin(d), math.cos(d)]])
    assert np.abs(dr1[:, :2] - turned).max() < 1e-6
    assert np.abs(rel).max() > 3.0  # the vehicle moved, so the check sees the turn


def test_radar_odometry_option_predicts_with_the_scan_to_scan_increment() -> None:
    cfg = PipelineConfig().with_overrides(ekf={"radar_odometry": True})
    sim = k2pi.Simulator("park", seed=7)
    slam = ScanSlam(sim.config, cfg)
    for rev in sim:
        if rev.t_s[0] >= 20.0:
            break
        slam.step(rev)
    assert slam.counts.get("odometry_radar", 0) >= 15
    est = np.array([r.pose for r in slam.results])
    gt = np.array([r.true_pose for r in slam.results])
    # Yaw increments (no absolute yaw) against the truth: radar-accurate.
    d = wrap(np.diff(est[:, 2]) - np.diff(gt[:, 2]))
    assert np.degrees(np.sqrt(np.mean(d**2))) < 0.5


@pytest.mark.parametrize("anchored", [True, False])
def test_scans_waiting_to_be_integrated_follow_their_frame(anchored: bool) -> None:
    """``imaging.anchor_scans``: a scan keeps its pose relative to the newest landmark frame of
    its revolution, so a correction that moves the vehicle and the recent frames together (a
    loop closure) moves the scans of the next stored image with them. Checked by moving the
    whole state rigidly: the image integrated at the moved vehicle is the same image when the
    scans are anchored, and a different one when they stay at their old world poses (the
    frame after a loop closure was registered 0.5-1.9 m off on park seeds 0-3 that way)."""
    cfg = PipelineConfig().with_overrides(imaging={"anchor_scans": anchored})
    sim = k2pi.Simulator("park", seed=3)
    slam = ScanSlam(sim.config, cfg)
    for rev in sim:
        if rev.t_s[0] >= 14.0:
            break
        slam.step(rev)
    assert slam.ekf is not None and len(slam.frames) >= 2
    n = cfg.imaging.integrate_scans
    v = np.array(slam.ekf.vehicle_pose)
    psi = float(v[2])
    before, valid0 = slam._integrated_image(v, psi, n)
    # A rigid correction T of every pose in the state (world_from_x ← T ∘ world_from_x).
    t = np.array([2.0, -1.0, math.radians(0.5)])
    # (The motion-model parameters after the vehicle pose, the odometer's scale, stay.)
    m = slam.ekf.num_params
    state = np.array(slam.ekf.state)
    poses = np.concatenate([state[:3], state[3 + m :]]).reshape(-1, 3)
    moved_poses = compose(t[None, :], poses).reshape(-1)
    moved = np.concatenate([moved_poses[:3], state[3 : 3 + m], moved_poses[3:]])
    slam.ekf = k2pi.TrajectoryEkf.from_state(moved, np.array(slam.ekf.covariance), num_params=m)
    after, valid1 = slam._integrated_image(compose(t, v), psi, n)
    both = np.isfinite(before) & np.isfinite(after)
    diff = np.abs(before[both] - after[both])
    if anchored:
        assert valid1 == pytest.approx(valid0, abs=1e-3)
        assert np.array_equal(np.isfinite(before), np.isfinite(after)) or np.mean(np.isfinite(before) != np.isfinite(after)) < 1e-3
        assert float(np.max(diff)) < 1e-2
    else:
        # The scans stayed where they were: the image moved by ≈ 2.2 m (≈ 3 cells).
        assert float(np.mean(diff > 1.0)) > 0.05


def test_the_odometer_scale_is_learnt_from_the_radar_matches() -> None:
    """park's odometer reads 1 % long (scenario ``odometer.scale_error`` 0.01, the truth
    here): with ``ekf.estimate_odometer_scale`` (the default since session 11) the filter's
    scale correction κ starts at 1 ± 3 % and, after 40 s of matches, is within 3σ of 1/1.01
    with σ below 1 %; without it the state has no parameter."""
    sim = k2pi.Simulator("park", seed=31)
    truth = 1.0 / (1.0 + 0.01)
    slam = ScanSlam(sim.config)
    off = ScanSlam(sim.config, PipelineConfig().with_overrides(ekf={"estimate_odometer_scale": False, "odometer_noise_frac": 0.02, "odometer_noise_m_per_sqrt_m": 0.0}))
    for rev in sim:
        if rev.t_s[0] >= 40.0:
            break
        slam.step(rev)
        off.step(rev)
    sc = slam.odometer_scale()
    assert sc is not None and slam.counts.get("updates_accepted", 0) >= 30
    assert sc["correction_std"] < 0.01
    assert abs(sc["correction"] - truth) <= 3 * sc["correction_std"], sc
    assert abs(sc["reads_long_pct"] - 100 * (1 / sc["correction"] - 1)) < 1e-12
    assert off.odometer_scale() is None and off.ekf is not None and off.ekf.num_params == 0


def _run_until(slam: ScanSlam, sim: k2pi.Simulator, t_stop_s: float) -> dict[int, np.ndarray]:
    """Steps ``slam`` through ``sim`` up to ``t_stop_s``; returns the true pose by revolution."""
    truth = {}
    for rev in sim:
        r = slam.step(rev)
        if r.true_pose is not None:
            truth[r.revolution] = np.array(r.true_pose)
        if rev.t_s[-1] >= t_stop_s:
            break
    return truth


def test_a_frame_records_the_scans_its_image_was_drawn_from() -> None:
    """``LandmarkFrame.scan_revolutions`` / ``scan_poses`` / ``pose_at_creation`` are what the
    stored image was made of: integrating the same scans at the recorded poses, in the image
    frame of the recorded pose, gives the stored image again."""
    sim = k2pi.Simulator("park", seed=5)
    slam = ScanSlam(sim.config)
    n = slam.config.imaging.integrate_scans
    checked = 0
    for rev in sim:
        made = len(slam.frames)
        slam.step(rev)
        if len(slam.frames) > made and len(slam._scans) >= 2:
            f = slam.frames[-1]
            k = len(f.scan_revolutions)
            assert 1 <= k <= n and f.scan_revolutions[-1] == f.revolution
            assert list(f.scan_revolutions) == sorted(f.scan_revolutions) and f.scan_poses.shape == (k, 3)
            scans = [s.moved(q) for s, q in zip(list(slam._scans)[-k:], f.scan_poses)]
            i_from_world = compose(np.array([0.0, 0.0, f.psi_rad]), inverse(f.pose_at_creation))
            again, _ = slam._image_stage_plan().integrate(scans, i_from_world)
            np.testing.assert_array_equal(np.isfinite(again), np.isfinite(f.image))
            assert float(np.nanmax(np.abs(again - f.image))) < 1e-4
            checked += 1
        if checked >= 3:
            break
    assert checked == 3


def test_cloned_scan_poses_keep_one_slot_per_scan_and_move_with_the_state() -> None:
    """``frames.clone_scan_poses``: the EKF holds one clone per scan of the integration window
    besides the landmark frames (slots reused, every index stable), and an image drawn at the
    clones' estimates moves rigidly with the state (a loop closure moves the clones through
    their correlation, like the anchored scans)."""
    cfg = PipelineConfig().with_overrides(frames={"clone_scan_poses": True})
    sim = k2pi.Simulator("park", seed=3)
    slam = ScanSlam(sim.config, cfg)
    n = cfg.imaging.integrate_scans
    _run_until(slam, sim, 20.0)
    assert slam.ekf is not None and len(slam.frames) >= 2
    slots = [c[0] for c in slam._scan_clones if c is not None]
    assert len(slots) == n and len(set(slots)) == n
    landmarks = {f.index for f in slam.frames}
    assert not landmarks & set(slots) and slam.gauge_index not in landmarks | set(slots)
    assert slam.ekf.num_frames == len(slam.frames) + n + 1  # + the gauge
    # The newest clone is the vehicle after its update: zero relative covariance.
    _, cov = slam.ekf.relative_pose(slots[-1])
    assert np.max(np.abs(cov)) < 1e-12
    v = np.array(slam.ekf.vehicle_pose)
    before, valid0 = slam._integrated_image(v, float(v[2]), n)
    t = np.array([2.0, -1.0, math.radians(0.5)])
    state = np.array(slam.ekf.state)
    m = int(slam.ekf.num_params)  # the odometer's scale: not a pose, it does not move
    poses = compose(t[None, :], np.concatenate([state[:3], state[3 + m:]]).reshape(-1, 3))
    moved = np.concatenate([poses[0], state[3:3 + m], poses[1:].reshape(-1)])
    slam.ekf = k2pi.TrajectoryEkf.from_state(moved, np.array(slam.ekf.covariance), num_params=m)
    after, valid1 = slam._integrated_image(compose(t, v), float(v[2]), n)
    both = np.isfinite(before) & np.isfinite(after)
    assert valid1 == pytest.approx(valid0, abs=1e-3)
    assert float(np.max(np.abs(before[both] - after[both]))) < 1e-2
