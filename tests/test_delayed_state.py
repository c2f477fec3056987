"""The trajectory (delayed-state) form of the paper's eq. 4: the same EKF with a landmark frame
made at every revolution (``[frames] new_frame_distance_m = 0.1``), so that the state *is* the
trajectory. A short simulated park drive against the simulator's true poses."""

from __future__ import annotations

import numpy as np

import k2pi
from k2pi.cli.process import metrics
from k2pi.pipeline import PipelineConfig, ScanSlam


def test_delayed_state_form_keeps_one_frame_per_revolution_and_the_trajectory_in_the_state() -> None:
    cfg = PipelineConfig().with_overrides(frames={"new_frame_distance_m": 0.1})
    sim = k2pi.Simulator("park", seed=23)
    slam = ScanSlam(sim.config, cfg)
    truth_end, t_az, pose_az = [], [], []  # per revolution: the true pose at its end; per azimuth
    for rev in sim:
        if rev.t_s[0] >= 30.0:
            break
        slam.step(rev)
        truth_end.append(rev.true_pose[-1])
        t_az.append(rev.t_s)
        pose_az.append(rev.true_pose)
    truth_end = np.array(truth_end)
    t_az, pose_az = np.concatenate(t_az), np.concatenate(pose_az)
    # A frame for the first revolution and for every revolution that moved ≥ 0.1 m (the
    # vehicle accelerates from rest: a few of the first ones do not).
    moved = np.hypot(*np.diff(truth_end[:, :2], axis=0).T) >= 0.1
    ekf = slam.ekf
    assert ekf is not None and ekf.is_positive_definite()
    assert len(slam.frames) == ekf.num_frames - 1 == 1 + int(moved.sum()) >= 25  # - the gauge
    assert ekf.dim == 3 + ekf.num_params + 3 * ekf.num_frames
    # The frames are the trajectory: the frames' final estimates (read from the state) against
    # the true pose at each frame's time, as an ATE after SE(2) alignment (the world-frame
    # estimate also carries the compass's unobservable rotation about the start).
    from k2pi.evaluation import evaluate, se2_to_se3

    t_f = np.array([f.t_s for f in slam.frames])
    est = np.array([ekf.frame_pose(f.index) for f in slam.frames])
    tru = np.array([pose_az[np.argmin(np.abs(t_az - t))] for t in t_f])
    to3 = lambda p: se2_to_se3(p[:, 0], p[:, 1], p[:, 2])  # noqa: E731
    ate_frames = evaluate(t_f, to3(est), t_f, to3(tru), align_mode="se2")["ate"]["rmse_m"]
    m = metrics(slam)
    assert m is not None
    dr = m["dead_reckoning"]["ate"]["rmse_m"]
    print(f"ATE of the frames (the state) {ate_frames:.3f} m, causal {m['slam']['ate']['rmse_m']:.3f} m, dead reckoning {dr:.3f} m")
    assert ate_frames < 0.25 and ate_frames < 0.5 * dr
    assert m["slam"]["ate"]["rmse_m"] < 0.5 * dr
