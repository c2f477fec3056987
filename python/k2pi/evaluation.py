"""Trajectory metrics: ATE (RMSE after a rigid alignment), RPE and the KITTI drift.

Conventions:
- A trajectory is ``(t_s (N,), poses (N, 4, 4))``, each pose ``world_from_body`` in SE(3);
  planar poses ``(x_m, y_m, yaw_rad)`` are lifted with :func:`se2_to_se3`.
- ``ate``: estimated positions are aligned to the ground truth by the rigid transform
  (no scale) that minimises the squared position error (Umeyama 1991 / Horn's closed form,
  in 3-D (``"se3"``) or in the plane about z (``"se2"``)); the RMSE of the residual
  positions is reported in metres.
- ``rpe``: for each pair ``(i, i + delta)`` the error ``(gt_i⁻¹ gt_j)⁻¹ (est_i⁻¹ est_j)``;
  RMSE of its translation (m) and of its rotation angle (deg).
- ``kitti_drift``: as the KITTI odometry devkit: segments that start every ``step`` frames
  and are 100, 200, …, 800 m long along the ground truth path (the first frame whose
  distance from the start exceeds the length ends the segment); for each, the
  relative-pose error ``(est_i⁻¹ est_j)⁻¹ (gt_i⁻¹ gt_j)`` divided by the length; the
  averages over all segments are ``translation_pct`` (%) and ``rotation_deg_per_m``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from k2pi.errors import InvalidInputError

KITTI_LENGTHS_M = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)


# --- poses -----------------------------------------------------------------------------
def se2_to_se3(x_m: np.ndarray, y_m: np.ndarray, yaw_rad: np.ndarray) -> np.ndarray:
    """(N, 4, 4) poses from planar components."""
    x, y, th = (np.asarray(v, dtype=np.float64) for v in (x_m, y_m, yaw_rad))
    n = len(x)
    out = np.tile(np.eye(4), (n, 1, 1))
    c, s = np.cos(th), np.sin(th)
    out[:, 0, 0], out[:, 0, 1], out[:, 1, 0], out[:, 1, 1] = c, -s, s, c
    out[:, 0, 3], out[:, 1, 3] = x, y
    return out


def quat_to_rot(q_xyzw: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations from unit quaternions (qx, qy, qz, qw), normalised first."""
    q = np.asarray(q_xyzw, dtype=np.float64)
    norm = np.linalg.norm(q, axis=1, keepdims=True)
    if np.any(norm == 0):
        raise InvalidInputError("quaternion of norm 0 in the trajectory")
    x, y, z, w = (q / norm).T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def _inv(t: np.ndarray) -> np.ndarray:
    out = np.tile(np.eye(4), t.shape[:-2] + (1, 1))
    rt = np.swapaxes(t[..., :3, :3], -1, -2)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rt, t[..., :3, 3])
    return out


def _angle(r: np.ndarray) -> np.ndarray:
    """Rotation angle (rad) of (…, 3, 3) rotations, as the KITTI devkit computes it."""
    d = 0.5 * (np.trace(r, axis1=-2, axis2=-1) - 1.0)
    return np.arccos(np.clip(d, -1.0, 1.0))


# --- TUM reading (until k2pi.trajectory_io lands) ----------------------------------------
def read_tum(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """A TUM trajectory file (``t x y z qx qy qz qw`` per line, ``#`` comments) →
    ``(t_s (N,), poses (N, 4, 4))``."""
    rows = []
    for lineno, line in enumerate(Path(path).read_text().splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.replace(",", " ").split()
        if len(parts) != 8:
            raise InvalidInputError(f"{path}:{lineno}: a TUM line has 8 values, got {len(parts)}")
        try:
            rows.append([float(v) for v in parts])
        except ValueError as exc:
            raise InvalidInputError(f"{path}:{lineno}: {exc}") from None
    if not rows:
        raise InvalidInputError(f"{path}: no poses")
    a = np.array(rows)
    if not np.all(np.isfinite(a)):
        raise InvalidInputError(f"{path}: non-finite values")
    poses = np.tile(np.eye(4), (len(a), 1, 1))
    poses[:, :3, :3] = quat_to_rot(a[:, 4:8])
    poses[:, :3, 3] = a[:, 1:4]
    return a[:, 0], poses


def write_tum(path: str | Path, t_s: np.ndarray, poses: np.ndarray) -> None:
    """Writes (N, 4, 4) poses as TUM lines (used by the tests and by ``k2pi eval``'s users)."""
    r = poses[:, :3, :3]
    tr = np.trace(r, axis1=1, axis2=2)
    qw = np.sqrt(np.maximum(0.0, 1.0 + tr)) / 2.0
    qx = np.sqrt(np.maximum(0.0, 1.0 + r[:, 0, 0] - r[:, 1, 1] - r[:, 2, 2])) / 2.0
    qy = np.sqrt(np.maximum(0.0, 1.0 - r[:, 0, 0] + r[:, 1, 1] - r[:, 2, 2])) / 2.0
    qz = np.sqrt(np.maximum(0.0, 1.0 - r[:, 0, 0] - r[:, 1, 1] + r[:, 2, 2])) / 2.0
    qx = np.copysign(qx, r[:, 2, 1] - r[:, 1, 2])
    qy = np.copysign(qy, r[:, 0, 2] - r[:, 2, 0])
    qz = np.copysign(qz, r[:, 1, 0] - r[:, 0, 1])
    with open(path, "w") as fh:
        fh.write("# t_s x_m y_m z_m qx qy qz qw\n")
        for i in range(len(t_s)):
            p = poses[i, :3, 3]
            fh.write(
                f"{t_s[i]:.6f} {p[0]:.6f} {p[1]:.6f} {p[2]:.6f} "
                f"{qx[i]:.9f} {qy[i]:.9f} {qz[i]:.9f} {qw[i]:.9f}\n"
            )


# --- association and alignment ----------------------------------------------------------
def associate(t_est: np.ndarray, t_gt: np.ndarray, max_dt_s: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i_est, i_gt) matching each estimate to the nearest ground-truth time
    within ``max_dt_s`` (both time arrays sorted)."""
    t_est, t_gt = np.asarray(t_est, float), np.asarray(t_gt, float)
    if np.any(np.diff(t_gt) < 0) or np.any(np.diff(t_est) < 0):
        raise InvalidInputError("trajectory time stamps must be non-decreasing")
    j = np.clip(np.searchsorted(t_gt, t_est), 1, len(t_gt) - 1) if len(t_gt) > 1 else np.zeros(len(t_est), int)
    if len(t_gt) > 1:
        j = np.where(np.abs(t_gt[j - 1] - t_est) <= np.abs(t_gt[j] - t_est), j - 1, j)
    ok = np.abs(t_gt[j] - t_est) <= max_dt_s
    return np.nonzero(ok)[0], j[ok]


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = False) -> tuple[np.ndarray, np.ndarray, float]:
    """(R, t, s) minimising Σ‖dst − (s R src + t)‖² for (N, d) point sets (Umeyama 1991)."""
    src, dst = np.asarray(src, float), np.asarray(dst, float)
    n, d = src.shape
    if n < 2:
        raise InvalidInputError(f"alignment needs at least 2 associated poses, got {n}")
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / n
    u, sig, vt = np.linalg.svd(cov)
    sgn = np.eye(d)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sgn[-1, -1] = -1.0
    r = u @ sgn @ vt
    s = float(np.trace(np.diag(sig) @ sgn) / (xs**2).sum() * n) if with_scale else 1.0
    t = mu_d - s * r @ mu_s
    return r, t, s


def align(est: np.ndarray, gt: np.ndarray, mode: str = "se3") -> np.ndarray:
    """The (4, 4) transform ``gt_world_from_est_world`` from position alignment."""
    out = np.eye(4)
    if mode == "none":
        return out
    if mode == "se3":
        r, t, _ = umeyama(est[:, :3, 3], gt[:, :3, 3])
        out[:3, :3], out[:3, 3] = r, t
    elif mode == "se2":
        r, t, _ = umeyama(est[:, :2, 3], gt[:, :2, 3])
        out[:2, :2], out[:2, 3] = r, t
    else:
        raise InvalidInputError(f"align must be 'se3', 'se2' or 'none', got {mode!r}")
    return out


# --- metrics ------------------------------------------------------------------------------
def _check_pair(est: np.ndarray, gt: np.ndarray) -> None:
    if est.shape != gt.shape or est.ndim != 3 or est.shape[1:] != (4, 4):
        raise InvalidInputError(f"est and gt must both be (N, 4, 4) poses, got {est.shape} and {gt.shape}")
    if len(est) < 2:
        raise InvalidInputError("need at least 2 poses")


def ate(est: np.ndarray, gt: np.ndarray, align_mode: str = "se3") -> dict[str, float]:
    """Absolute trajectory error of associated poses after rigid alignment (metres)."""
    _check_pair(est, gt)
    a = align(est, gt, align_mode)
    p = est[:, :3, 3] @ a[:3, :3].T + a[:3, 3]
    e = np.linalg.norm(p - gt[:, :3, 3], axis=1)
    return {
        "rmse_m": float(np.sqrt(np.mean(e**2))),
        "mean_m": float(e.mean()),
        "median_m": float(np.median(e)),
        "max_m": float(e.max()),
        "n": int(len(e)),
    }


def rpe(est: np.ndarray, gt: np.ndarray, delta: int = 1) -> dict[str, float]:
    """Relative pose error over ``delta`` frames: RMSE of translation (m) and rotation (deg)."""
    _check_pair(est, gt)
    if not 1 <= delta < len(est):
        raise InvalidInputError(f"delta must be in 1..{len(est) - 1}, got {delta}")
    d_gt = _inv(gt[:-delta]) @ gt[delta:]
    d_est = _inv(est[:-delta]) @ est[delta:]
    err = _inv(d_gt) @ d_est
    te = np.linalg.norm(err[:, :3, 3], axis=1)
    re = np.rad2deg(_angle(err[:, :3, :3]))
    return {
        "delta_frames": int(delta),
        "translation_rmse_m": float(np.sqrt(np.mean(te**2))),
        "rotation_rmse_deg": float(np.sqrt(np.mean(re**2))),
        "translation_mean_m": float(te.mean()),
        "rotation_mean_deg": float(re.mean()),
        "n": int(len(te)),
    }


def kitti_drift(
    est: np.ndarray, gt: np.ndarray, lengths_m: tuple[float, ...] = KITTI_LENGTHS_M, step: int = 10
) -> dict[str, Any]:
    """KITTI odometry drift: mean translation error (%) and rotation error (deg/m) over all
    segments of the given lengths (see the module docstring). ``n_segments`` = 0 (and NaN
    metrics) when the path is shorter than the shortest length."""
    _check_pair(est, gt)
    steps = np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1)
    dist = np.concatenate([[0.0], np.cumsum(steps)])
    t_errs, r_errs = [], []
    per_length: dict[str, list[float]] = {}
    for first in range(0, len(gt), step):
        for length in lengths_m:
            beyond = np.nonzero(dist > dist[first] + length)[0]
            if len(beyond) == 0:
                continue
            last = int(beyond[0])
            d_gt = _inv(gt[first]) @ gt[last]
            d_est = _inv(est[first]) @ est[last]
            err = _inv(d_est) @ d_gt
            t_errs.append(np.linalg.norm(err[:3, 3]) / length)
            r_errs.append(float(_angle(err[:3, :3])) / length)
            per_length.setdefault(f"{length:g}", []).append(t_errs[-1])
    if not t_errs:
        return {"translation_pct": math.nan, "rotation_deg_per_m": math.nan, "n_segments": 0}
    return {
        "translation_pct": float(100.0 * np.mean(t_errs)),
        "rotation_deg_per_m": float(np.rad2deg(np.mean(r_errs))),
        "n_segments": len(t_errs),
        "translation_pct_by_length": {k: float(100 * np.mean(v)) for k, v in per_length.items()},
    }


def evaluate(
    t_est: np.ndarray,
    est: np.ndarray,
    t_gt: np.ndarray,
    gt: np.ndarray,
    align_mode: str = "se3",
    max_dt_s: float = 0.02,
    rpe_delta: int = 1,
) -> dict[str, Any]:
    """All metrics of an estimated trajectory against a ground truth, after association."""
    i_est, i_gt = associate(t_est, t_gt, max_dt_s)
    if len(i_est) < 2:
        raise InvalidInputError(
            f"only {len(i_est)} estimated poses have a ground-truth pose within {max_dt_s} s"
        )
    e, g = est[i_est], gt[i_gt]
    path = float(np.sum(np.linalg.norm(np.diff(g[:, :3, 3], axis=0), axis=1)))
    return {
        "associated": int(len(i_est)),
        "estimated": int(len(t_est)),
        "path_length_m": path,
        "align": align_mode,
        "ate": ate(e, g, align_mode),
        "rpe": rpe(e, g, min(rpe_delta, len(e) - 1)),
        "kitti": kitti_drift(e, g),
        # End-point error with both trajectories started from the same pose (loop closure).
        "final_position_error_m": float(
            np.linalg.norm((_inv(_inv(g[0]) @ g[-1]) @ (_inv(e[0]) @ e[-1]))[:3, 3])
        ),
    }


def evaluate_files(est_path: str | Path, gt_path: str | Path, **kwargs: Any) -> dict[str, Any]:
    """:func:`evaluate` on two TUM files."""
    t_est, est = read_tum(est_path)
    t_gt, gt = read_tum(gt_path)
    out = evaluate(t_est, est, t_gt, gt, **kwargs)
    out["estimate_file"], out["ground_truth_file"] = str(est_path), str(gt_path)
    return out


# --- filter consistency: the NEES and its Monte-Carlo test --------------------------------
#
# Bar-Shalom, Li & Kirubarajan, *Estimation with Applications to Tracking and Navigation*
# (2001), §5.4.2: the normalised estimation error squared of run i at time k is
# ε_k^i = x̃_k^iᵀ P_k^{i −1} x̃_k^i; if the filter is consistent (errors zero-mean Gaussian with
# the covariance it reports) ε_k^i is χ² with n = dim(x) degrees of freedom. Over M independent
# Monte-Carlo runs of one scenario the average ε̄_k = (1/M) Σ_i ε_k^i has M ε̄_k ~ χ²_{nM}, so
# at each k the two-sided acceptance region of probability 1 − α is
# [χ²_{nM}(α/2) / M, χ²_{nM}(1 − α/2) / M]; a consistent filter has ε̄_k inside it at a
# fraction ≈ 1 − α of the times k (the k are tested one by one; they are not independent).


def _regularized_lower_gamma(a: float, x: float) -> float:
    """P(a, x) = γ(a, x) / Γ(a), the regularised lower incomplete gamma function: the power
    series for x < a + 1, else 1 − Q(a, x) from Legendre's continued fraction for Q (evaluated
    by the modified Lentz method). Relative accuracy ≈ 1e-14 for the a, x used here."""
    if x <= 0.0:
        return 0.0
    log_prefactor = -x + a * math.log(x) - math.lgamma(a)
    if x < a + 1.0:
        term = 1.0 / a
        total = term
        n = 0
        while abs(term) > abs(total) * 1e-16 and n < 10_000:
            n += 1
            term *= x / (a + n)
            total += term
        return min(1.0, total * math.exp(log_prefactor))
    tiny = 1e-300
    b = x + 1.0 - a
    c = 1.0 / tiny
    d = 1.0 / b
    h = d
    for i in range(1, 10_000):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        d = tiny if abs(d) < tiny else d
        c = b + an / c
        c = tiny if abs(c) < tiny else c
        d = 1.0 / d
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < 1e-16:
            break
    return max(0.0, 1.0 - math.exp(log_prefactor) * h)


def chi2_cdf(x: float, dof: int) -> float:
    """The χ² cumulative distribution with ``dof`` degrees of freedom at ``x``."""
    if not (isinstance(dof, (int, np.integer)) and dof >= 1):
        raise InvalidInputError(f"dof must be a positive integer, got {dof!r}")
    return _regularized_lower_gamma(0.5 * dof, 0.5 * float(x))


def chi2_quantile(p: float, dof: int) -> float:
    """The ``p`` quantile of χ² with ``dof`` degrees of freedom (the x with
    ``chi2_cdf(x, dof) = p``), by bisection on :func:`chi2_cdf` to a relative 1e-13; the
    tests check it against scipy.stats.chi2.ppf."""
    if not (isinstance(dof, (int, np.integer)) and dof >= 1):
        raise InvalidInputError(f"dof must be a positive integer, got {dof!r}")
    if not 0.0 < p < 1.0:
        raise InvalidInputError(f"p must be in (0, 1), got {p!r}")
    lo, hi = 0.0, max(1.0, float(dof))
    while chi2_cdf(hi, dof) < p:
        lo, hi = hi, 2.0 * hi
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if chi2_cdf(mid, dof) < p:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-13 * hi:
            break
    return 0.5 * (lo + hi)


def nees_bounds(dof: int, runs: int = 1, confidence: float = 0.95) -> tuple[float, float]:
    """The two-sided ``confidence`` region of the NEES of a ``dof``-dimensional state averaged
    over ``runs`` independent runs: ``(χ²_{dof·runs}(α/2) / runs, χ²_{dof·runs}(1 − α/2) / runs)``,
    α = 1 − confidence (Bar-Shalom et al. §5.4.2). ``runs = 1`` is the single-run χ²_dof region
    (0.216, 9.35 for dof 3)."""
    if not (isinstance(dof, (int, np.integer)) and dof >= 1):
        raise InvalidInputError(f"dof must be a positive integer, got {dof!r}")
    if not (isinstance(runs, (int, np.integer)) and runs >= 1):
        raise InvalidInputError(f"runs must be a positive integer, got {runs!r}")
    if not 0.0 < confidence < 1.0:
        raise InvalidInputError(f"confidence must be in (0, 1), got {confidence!r}")
    a = 0.5 * (1.0 - confidence)
    k = int(dof) * int(runs)
    return chi2_quantile(a, k) / runs, chi2_quantile(1.0 - a, k) / runs


def nees(errors: np.ndarray, covariances: np.ndarray) -> np.ndarray:
    """ε = eᵀ P⁻¹ e for each row: ``errors`` (K, n), ``covariances`` (K, n, n) → (K,).
    A row with a NaN gives NaN (missing); a singular or non-finite covariance gives +inf
    (a filter that claims certainty it does not have). Angles must already be wrapped."""
    e = np.asarray(errors, dtype=np.float64)
    c = np.asarray(covariances, dtype=np.float64)
    if e.ndim != 2 or c.ndim != 3 or c.shape != (e.shape[0], e.shape[1], e.shape[1]):
        raise InvalidInputError(f"errors must be (K, n) and covariances (K, n, n), got {e.shape} and {c.shape}")
    out = np.full(len(e), np.nan)
    for k in range(len(e)):
        if np.isnan(e[k]).any():
            continue
        try:
            if not np.isfinite(c[k]).all():
                raise np.linalg.LinAlgError("non-finite covariance")
            out[k] = float(e[k] @ np.linalg.solve(c[k], e[k]))
        except np.linalg.LinAlgError:
            out[k] = math.inf
    return out


def monte_carlo_nees(nees_runs: np.ndarray, dof: int, confidence: float = 0.95) -> dict[str, Any]:
    """The Monte-Carlo NEES test (Bar-Shalom et al. §5.4.2) over M runs of one scenario.

    ``nees_runs`` (M, K): the NEES of run i at time k (the same K times in every run; NaN where
    a run has no value, e.g. before its gauge exists). At each k with M_k ≥ 1 values the average
    ε̄_k is compared with :func:`nees_bounds` ``(dof, M_k, confidence)``. Returns (arrays of
    length K, NaN where M_k = 0): ``runs`` (M_k), ``anees`` (ε̄_k), ``lower``, ``upper``,
    ``inside`` / ``below`` / ``above`` (bool); and over the times tested: ``n_times``,
    ``within``, ``below_fraction``, ``above_fraction`` (fractions), ``mean`` (the grand average
    of every ε, n for a consistent filter), ``runs_max`` (M), ``dof``, ``confidence``,
    ``bounds`` (the region for M runs)."""
    a = np.asarray(nees_runs, dtype=np.float64)
    if a.ndim != 2:
        raise InvalidInputError(f"nees_runs must be (runs, times), got shape {a.shape}")
    if np.any(a[~np.isnan(a)] < 0):
        raise InvalidInputError("nees_runs has negative values (a NEES is ≥ 0)")
    present = ~np.isnan(a)
    m_k = present.sum(axis=0)
    with np.errstate(invalid="ignore"):
        anees = np.where(m_k > 0, np.nansum(np.where(present, a, 0.0), axis=0) / np.maximum(m_k, 1), np.nan)
    lower = np.full(a.shape[1], np.nan)
    upper = np.full(a.shape[1], np.nan)
    for m in np.unique(m_k[m_k > 0]):
        lo, hi = nees_bounds(dof, int(m), confidence)
        lower[m_k == m], upper[m_k == m] = lo, hi
    tested = m_k > 0
    below = tested & (anees < lower)
    above = tested & (anees > upper)
    inside = tested & ~below & ~above
    n = int(tested.sum())
    frac = (lambda b: float(b.sum() / n)) if n else (lambda b: math.nan)
    finite = a[present]
    return {
        "runs": m_k, "anees": anees, "lower": lower, "upper": upper,
        "inside": inside, "below": below, "above": above,
        "n_times": n, "within": frac(inside), "below_fraction": frac(below), "above_fraction": frac(above),
        "mean": float(np.mean(finite)) if finite.size else math.nan,
        "runs_max": int(a.shape[0]), "dof": int(dof), "confidence": float(confidence),
        "bounds": list(nees_bounds(dof, int(a.shape[0]), confidence)) if a.shape[0] else [math.nan, math.nan],
    }
