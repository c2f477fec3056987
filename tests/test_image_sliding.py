"""The onboard sliding window of scan images (``k2pi._core.SlidingScanIntegrator``) against an
independent numpy computation: every scan warped bilinearly (0 outside, valid mask ``p > 0``
blended alike) into the fixed north-up grid in float64, the last ``window`` scans summed from
scratch, the mean in dB where the mask sum exceeds 0.5."""

from __future__ import annotations

import math

import numpy as np
import pytest

from k2pi._core import ImageStage, ScanImage, SlidingScanIntegrator

W, CELL = 64, 0.5
N_AZ = 180


def np_warp(img: np.ndarray, grid_from_image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(power, mask) of the (W, W) image drawn in frame A warped into the grid B, float64."""
    x, y, yaw = grid_from_image
    c = (W - 1) / 2.0
    i, j = np.mgrid[0:W, 0:W].astype(np.float64)
    xb, yb = (j - c) * CELL, (c - i) * CELL
    # A point of B in A: R(−yaw)·(p − t).
    dx, dy = xb - x, yb - y
    xa = math.cos(yaw) * dx + math.sin(yaw) * dy
    ya = -math.sin(yaw) * dx + math.cos(yaw) * dy
    col, row = xa / CELL + c, c - ya / CELL
    c0, r0 = np.floor(col), np.floor(row)
    val = np.zeros((W, W))
    msk = np.zeros((W, W))
    src = img.astype(np.float64)
    for dr in (0, 1):
        for dc in (0, 1):
            rr, cc = r0 + dr, c0 + dc
            wgt = (1.0 - np.abs(row - rr)) * (1.0 - np.abs(col - cc))
            inside = (rr >= 0) & (cc >= 0) & (rr < W) & (cc < W)
            p = np.where(inside, src[np.clip(rr, 0, W - 1).astype(int), np.clip(cc, 0, W - 1).astype(int)], 0.0)
            val += np.where(inside, wgt * p, 0.0)
            msk += np.where(inside & (p > 0), wgt, 0.0)
    return val, msk


def grid_from_image(integ: SlidingScanIntegrator, s: ScanImage) -> np.ndarray:
    cx, cy = integ.centre
    x, y, yaw = s.world_from_image
    return np.array([x - cx, y - cy, yaw])


def make_scans(count: int) -> list[ScanImage]:
    r = 3.0 + 0.25 * np.arange(48)
    stage = ImageStage(r, N_AZ, W, CELL, gate_min_m=3.0)
    rng = np.random.default_rng(5)
    scans = []
    for k in range(count):
        rows = np.arange(N_AZ)
        if k % 3 == 0:
            rows = rows[(rows < 20 * (k % 7)) | (rows >= 20 * (k % 7) + 9)]  # a missing wedge
        az = rows * 2 * math.pi / N_AZ
        level = 110.0 if k == 4 else 0.0  # one scan 10^11 brighter than the others
        power = (level + 5.0 + 20.0 * rng.random((len(rows), len(r)))).astype(np.float32)
        s = k * 0.5
        x, y = 4.0 * math.cos(s), 2.5 * math.sin(s) + (9.0 if k % 5 == 2 else 0.0)  # some partly outside
        yaw = 0.2 + 0.005 * k
        t = np.arange(N_AZ) / N_AZ - 0.5
        row_poses = np.stack([x + 1.5 * t, np.full(N_AZ, y), yaw + 0.004 * t], axis=1)
        img = stage.scan_image(az, power, (x, y, yaw), row_poses)
        if k % 4 == 1:  # re-registered with a small yaw correction (rotated warp)
            wfr = img.world_from_radar
            img = img.moved((wfr[0] + 0.1, wfr[1], wfr[2] + 0.01))
        scans.append(img)
    return scans


def check(integ: SlidingScanIntegrator, window_scans: list[ScanImage], select: np.ndarray | None = None) -> int:
    val = np.zeros((W, W))
    msk = np.zeros((W, W))
    for s in window_scans:
        v, m = np_warp(s.linear_power(), grid_from_image(integ, s))
        val += v
        msk += m
    sel = np.ones((W, W), bool) if select is None else select
    sel = sel & (np.abs(msk - 0.5) > 1e-4)  # on the validity threshold either answer is right
    got = integ.mean_db()
    ok = msk > 0.5
    np.testing.assert_array_equal(np.isnan(got[sel]), ~ok[sel])
    with np.errstate(divide="ignore"):
        want = 10.0 * np.log10(np.maximum(val, 1e-30) / np.maximum(msk, 1e-6))
    both = sel & ok
    if both.any():
        assert np.max(np.abs(got[both] - want[both])) < 5e-4
    np.testing.assert_allclose(integ.mask_sums()[sel], msk[sel], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(integ.power_sums()[sel], val[sel], rtol=1e-5, atol=1e-5)
    return int(both.sum())


def test_sliding_window_matches_numpy_from_scratch() -> None:
    scans = make_scans(14)
    integ = SlidingScanIntegrator(W, CELL, window=4, centre=(0.5, -0.5))
    for k, s in enumerate(scans):
        integ.push(s)
        assert integ.scans == min(k + 1, 4)
        n = check(integ, scans[max(0, k - 3) : k + 1])
        assert n > W * W // 4
        assert abs(integ.valid_fraction - np.isfinite(integ.mean_db()).mean()) < 1e-9
    assert integ.pushed == 14


def test_recentre_by_whole_cells() -> None:
    scans = make_scans(9)
    integ = SlidingScanIntegrator(W, CELL, window=3)
    for s in scans[:5]:
        integ.push(s)
    assert integ.recentre(-6.2, 3.1) == (-12, 6)
    assert integ.centre == (-6.0, 3.0)
    assert integ.image_from_world == (6.0, -3.0, 0.0)
    i, j = np.mgrid[0:W, 0:W]
    stayed = (i >= 6) & (j >= 12)  # new [i][j] = old [i - sy][j + sx] = old [i - 6][j - 12]
    check(integ, scans[2:5], stayed)
    assert np.all(np.isnan(integ.mean_db()[~stayed]))
    integ.push(scans[5])
    check(integ, scans[3:6], stayed)
    assert check(integ, scans[5:6], ~stayed) > 0


def shifted(mask: np.ndarray, sx: int, sy: int) -> np.ndarray:
    """The grid moved (sx, sy) cells east/north: new [i][j] = old [i - sy][j + sx], False
    where it entered."""
    out = np.zeros_like(mask)
    i, j = np.mgrid[0:W, 0:W]
    si, sj = i - sy, j + sx
    inside = (si >= 0) & (si < W) & (sj >= 0) & (sj < W)
    out[inside] = mask[si[inside], sj[inside]]
    return out


def test_push_at_follows_the_vehicle() -> None:
    """The grid re-centred on every scan (``push_at``): after each push, the cells that stayed
    in the grid since the oldest scan of the window arrived hold the numpy from-scratch mean of
    the window; the cells that entered since hold what the later scans reached."""
    scans = make_scans(10)
    integ = SlidingScanIntegrator(W, CELL, window=3)
    stayed: list[np.ndarray] = []  # per pushed scan: the cells in the grid ever since
    moved = 0
    for k, s in enumerate(scans):
        x, y, _ = s.world_from_radar
        before = integ.centre
        sx, sy = integ.push_at(s, 0.5 * x, 0.5 * y)
        moved += abs(sx) + abs(sy)
        assert integ.centre == pytest.approx((before[0] + sx * CELL, before[1] + sy * CELL))
        assert abs(integ.centre[0] - 0.5 * x) <= CELL / 2 + 1e-9 and abs(integ.centre[1] - 0.5 * y) <= CELL / 2 + 1e-9
        stayed = [shifted(m, sx, sy) for m in stayed] + [np.ones((W, W), bool)]
        first = max(0, k - 2)
        assert check(integ, scans[first : k + 1], stayed[first]) > 0
        if k >= 3:  # cells that entered after the oldest scan: the scans pushed since they did
            fresh = stayed[first + 1] & ~stayed[first]
            if fresh.any():
                check(integ, scans[first + 1 : k + 1], fresh & stayed[first + 1])
    assert moved > 10
    with pytest.raises(ValueError):
        integ.push_at(scans[0], float("nan"), 0.0)
    assert integ.pushed == 10


def test_bad_input() -> None:
    with pytest.raises(ValueError, match="width"):
        SlidingScanIntegrator(63, CELL)
    with pytest.raises(ValueError, match="window"):
        SlidingScanIntegrator(W, CELL, window=0)
    integ = SlidingScanIntegrator(W, CELL)
    small = ImageStage(3.0 + 0.25 * np.arange(20), N_AZ, 16, CELL, gate_min_m=3.0)
    az = np.arange(N_AZ) * 2 * math.pi / N_AZ
    s = small.scan_image(az, np.full((N_AZ, 20), 10.0, np.float32), (0.0, 0.0, 0.0), np.zeros((N_AZ, 3)))
    with pytest.raises(ValueError, match="scan"):
        integ.push(s)
    with pytest.raises(ValueError):
        integ.recentre(float("nan"), 0.0)
    assert integ.scans == 0 and np.all(np.isnan(integ.mean_db()))
