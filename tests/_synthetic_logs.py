"""Synthetic ``scripts/park_sweep.py --log`` trajectory logs with a known truth, for the tests of
the evaluation scripts."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def write_straight_run(logs: Path, stem: str, err: np.ndarray, cov: np.ndarray, gauge_index: int = 0) -> None:
    """``logs/STEM_trajectory.npz`` for a straight drive (1 m per revolution along x, yaw 0,
    ``len(err)`` revolutions) estimated with errors ``err`` (N, 3) and reported covariance
    ``cov`` (3, 3), world and gauge-relative alike. The first landmark frame is made at
    revolution 0 with EKF index ``gauge_index``, at the true pose exactly, so the relative pose's
    error is the pose's error (truth yaw 0) and its covariance the pose's."""
    n = len(err)
    truth = np.column_stack([np.arange(n, dtype=float), np.zeros(n), np.zeros(n)])
    covs = np.repeat(np.asarray(cov, dtype=float)[None], n, axis=0)
    new_frame = np.full(n, -1)
    new_frame[0] = gauge_index
    gauge_rel = truth - truth[0] + err
    gauge_rel[0] = np.nan
    np.savez(
        logs / f"{stem}_trajectory.npz",
        revolution=np.arange(n), t_s=np.arange(n, dtype=float), pose=truth + err, truth=truth, covariance=covs,
        new_frame=new_frame, gauge_relative=gauge_rel, gauge_covariance=covs,
    )
