"""The pipeline's image stage (``k2pi._core.ImageStage``, Rust) against the independent Python
implementation it replaced (numpy + scipy, exact bilinear and exact Gaussian), on simulated
revolutions run through the real pipeline; plus bad input and the OpenCV path where installed."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

import k2pi
from k2pi._core import ImageStage, ScanImage, warp_rigid
from k2pi.errors import InvalidInputError
from k2pi.pipeline import PipelineConfig, ScanSlam, compose, inverse

scipy_ndimage = pytest.importorskip("scipy.ndimage")


# ---- the reference: the pipeline's former Python image stage (scipy path) -----------------


def ref_scan_image(slam: ScanSlam, t_s: np.ndarray, az: np.ndarray, power: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(linear power with 0 where empty, valid mask, world_from_image): the image north-up at
    the radar's mid position, each output row looked up with the pose of the measured row
    nearest its direction in the radar frame (or, if the stage is not north-up, in the
    radar frame at mid time with the pose of the same row)."""
    n_az = slam.radar.azimuths_per_revolution
    step = 2 * math.pi / n_az
    rows = np.round(np.mod(az, 2 * math.pi) / step).astype(np.int64) % n_az
    full = np.full((n_az, power.shape[1]), np.nan, dtype=np.float32)
    full[rows] = power
    t_full = np.interp(np.arange(n_az), np.sort(rows), t_s[np.argsort(rows)]) if len(rows) > 1 else np.full(n_az, t_s[0])
    t_mid = 0.5 * (float(t_s[0]) + float(t_s[-1]))
    wfv = slam._dr_poses(np.concatenate([[t_mid], t_full]))
    wfr = compose(wfv, slam._mount[None, :])
    ref = wfr[0]
    if slam._image_stage_plan().north_up:
        frame = np.array([ref[0], ref[1], 0.0])  # world_from_image: north-up at the mid position
        # Output row a (world direction a·step) is seen first-guess by the radar row nearest a·step − yaw_mid.
        k_rows = (np.arange(n_az) - int(np.round(ref[2] / step))) % n_az
    else:
        frame, k_rows = ref, np.arange(n_az)
    if slam.config.imaging.motion_compensation:
        # … and truly by the row k whose own yaw turns it that way: k = row(φ_a − yaw_k),
        # iterated from the first guess (at most 4 times, stopping where it is fixed).
        phi = np.arange(n_az) * step + frame[2]
        for _ in range(4):
            nxt = np.round(np.mod(phi - wfr[1:][k_rows, 2], 2 * math.pi) / step).astype(np.int64) % n_az
            if np.array_equal(nxt, k_rows):
                break
            k_rows = nxt
    row_poses = wfr[1:][k_rows] if slam.config.imaging.motion_compensation else np.repeat(ref[None, :], n_az, axis=0)
    k_from_ref = inverse(compose(inverse(frame)[None, :], row_poses))
    theta = np.arange(n_az) * step
    r = slam.range_m
    px = r[None, :] * np.cos(theta)[:, None]
    py = r[None, :] * np.sin(theta)[:, None]
    c, s_ = np.cos(k_from_ref[:, 2])[:, None], np.sin(k_from_ref[:, 2])[:, None]
    qx = k_from_ref[:, 0:1] + c * px - s_ * py
    qy = k_from_ref[:, 1:2] + s_ * px + c * py
    rs = np.hypot(qx, qy)
    ts = np.mod(np.arctan2(qy, qx), 2 * math.pi)
    dh = slam.radar.mount_height_m - slam.config.imaging.target_height_m
    rs = np.sqrt(rs * rs + dh * dh)
    comp = scipy_ndimage.map_coordinates(full, [ts / step, (rs - r[0]) / (r[1] - r[0])], order=1, mode="grid-wrap", cval=np.nan)
    comp[(rs < r[0]) | (rs > r[-1])] = np.nan
    if slam.config.imaging.normalise:
        with np.errstate(all="ignore"), __import__("warnings").catch_warnings():
            __import__("warnings").simplefilter("ignore", RuntimeWarning)
            med = np.nanmedian(comp, axis=0)
        comp = comp - np.where(np.isfinite(med), med, 0.0)[None, :]
    ci = slam.config.imaging
    plan = k2pi.CartesianPlan(
        slam.range_m, np.arange(n_az) * step, ci.width_px, ci.cell_m, frame="world",
        gate_min_m=ci.gate_min_m, max_azimuth_gap_rad=math.radians(ci.max_azimuth_gap_deg),
    )
    img = plan.apply(np.ascontiguousarray(comp, dtype=np.float32))
    valid = np.isfinite(img)
    lin = np.where(valid, np.power(10.0, np.where(valid, img, 0.0) / 10.0), 0.0).astype(np.float32)
    return lin, valid.astype(np.float32), frame


def ref_warp(img: np.ndarray, b_from_a: np.ndarray, cell_m: float, engine: str = "scipy") -> np.ndarray:
    """Bilinear, 0 outside the source, blending with that 0 at the border (OpenCV's
    BORDER_CONSTANT = scipy's ``grid-constant``)."""
    w = img.shape[0]
    a_from_b = inverse(b_from_a)
    cth, sth = math.cos(a_from_b[2]), math.sin(a_from_b[2])
    a2 = np.array([[cth, sth], [-sth, cth]])
    cc = np.array([(w - 1) / 2.0, (w - 1) / 2.0])
    b = cc + np.array([a_from_b[0], -a_from_b[1]]) / cell_m - a2 @ cc
    if engine == "cv2":
        import cv2

        m = np.hstack([a2, b[:, None]]).astype(np.float64)
        return cv2.warpAffine(img, m, (w, w), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    p = np.array([[0, 1], [1, 0]])
    return scipy_ndimage.affine_transform(img.astype(np.float64), p @ a2 @ p, offset=p @ b, order=1, mode="grid-constant", cval=0.0)


def ref_integrated(slam: ScanSlam, scans: list[tuple[np.ndarray, np.ndarray, np.ndarray]], dr_end: np.ndarray, psi_k: float,
                   engine: str = "scipy") -> tuple[np.ndarray, float]:
    ci = slam.config.imaging
    i_from_world = compose(np.array([0.0, 0.0, psi_k]), inverse(dr_end))
    acc = cnt = None
    for lin, mask, wfr in scans:
        b_from_a = compose(i_from_world, wfr)
        a = ref_warp(lin, b_from_a, ci.cell_m, engine)
        m = ref_warp(mask, b_from_a, ci.cell_m, engine)
        acc = a if acc is None else acc + a
        cnt = m if cnt is None else cnt + m
    assert acc is not None and cnt is not None
    ok = cnt > 0.5
    with np.errstate(divide="ignore", invalid="ignore"):
        img = np.where(ok, 10.0 * np.log10(np.maximum(acc, 1e-30) / np.maximum(cnt, 1e-6)), np.nan)
    hp = ci.highpass_m
    if hp > 0:
        sig = hp / ci.cell_m
        filled = np.where(ok, img, 0.0)
        if engine == "cv2":
            import cv2

            bf = cv2.GaussianBlur(filled.astype(np.float32), (0, 0), sig)
            bw = cv2.GaussianBlur(ok.astype(np.float32), (0, 0), sig)
        else:
            bf = scipy_ndimage.gaussian_filter(filled, sig, mode="reflect", truncate=4.0)
            bw = scipy_ndimage.gaussian_filter(ok.astype(np.float64), sig, mode="reflect", truncate=4.0)
        img = np.where(ok, img - bf / np.maximum(bw, 1e-6), np.nan)
    if ci.normalise or hp > 0:
        img = np.where(ok, np.maximum(img, ci.floor_db), np.nan)
    return img.astype(np.float32), float(ok.mean())


def _key(scan: Any) -> bytes:
    return scan.linear_power().tobytes()


class Checked(ScanSlam):
    """The real pipeline, recording the Rust stage's output next to the reference's."""

    def __init__(self, *a: Any, engine: str = "scipy", **kw: Any) -> None:
        super().__init__(*a, **kw)
        self.engine = engine
        self.ref_scans: dict[bytes, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}
        self.scan_pairs: list[tuple[Any, tuple[np.ndarray, np.ndarray, np.ndarray]]] = []
        self.image_pairs: list[tuple[np.ndarray, float, np.ndarray, float]] = []

    def _scan_image(self, t_s: np.ndarray, az: np.ndarray, power: np.ndarray) -> Any:
        out = super()._scan_image(t_s, az, power)
        ref = ref_scan_image(self, t_s, az, power)
        self.ref_scans[_key(out)] = (*ref, np.array(out.world_from_radar))
        self.scan_pairs.append((out, ref))
        return out

    def _integrated_image(self, dr_end: np.ndarray, psi_k: float, n_scans: int, placed: list[Any] | None = None) -> tuple[np.ndarray, float]:
        img, valid = super()._integrated_image(dr_end, psi_k, n_scans, placed)
        # The pipeline re-registers scans (ScanImage.moved): look the reference up by content
        # and place it where the scan's image frame is now (the reference's own frame turned
        # and moved with the radar: world_from_radar_now ∘ radar_from_image).
        refs = []
        for s in list(self._scans)[-n_scans:]:
            lin, mask, frame0, wfr0 = self.ref_scans[_key(s)]
            radar_from_image = compose(inverse(wfr0), frame0)
            refs.append((lin, mask, compose(np.array(s.world_from_radar), radar_from_image)))
        rimg, rvalid = ref_integrated(self, refs, dr_end, psi_k, self.engine)
        self.image_pairs.append((img, valid, rimg, rvalid))
        return img, valid


def _run(config: PipelineConfig, n_revs: int, engine: str = "scipy", seed: int = 4) -> Checked:
    sim = k2pi.Simulator("park", seed=seed)
    slam = Checked(sim.config, config, engine=engine)
    for _ in range(n_revs):
        rev = sim.next_revolution()
        assert rev is not None
        slam.step(rev)
    return slam


SMALL = PipelineConfig().with_overrides(imaging={"width_px": 128, "cell_m": 1.2})


@pytest.fixture(scope="module")
def small_run() -> Checked:
    return _run(SMALL, 5)


def test_scan_images_match_the_python_reference(small_run: Checked) -> None:
    assert len(small_run.scan_pairs) == 5
    for out, (lin, mask, frame) in small_run.scan_pairs:
        assert isinstance(out, ScanImage)
        # North-up at the mid position (the reference's frame), the radar's yaw kept apart.
        assert np.allclose(out.world_from_image, frame, atol=1e-9)
        assert np.allclose(out.world_from_radar[:2], frame[:2], atol=1e-12)
        got = out.linear_power()
        gv = got > 0
        rv = mask > 0.5
        # Both say the same cells hold data (a few may differ where a sample sits exactly on
        # the edge of the range axis).
        assert np.mean(gv != rv) < 1e-3
        assert out.valid_cells == int(gv.sum()) and gv.sum() > 0.5 * gv.size
        both = gv & rv
        err_db = np.abs(10 * np.log10(got[both]) - 10 * np.log10(lin[both]))
        assert np.max(err_db) < 1e-3, np.max(err_db)
        assert np.mean(err_db) < 1e-4  # f32 polar coordinates: seen 2.4e-5 dB


def test_integrated_images_match_the_python_reference(small_run: Checked) -> None:
    assert len(small_run.image_pairs) >= 5
    for img, valid, rimg, rvalid in small_run.image_pairs:
        gv, rv = np.isfinite(img), np.isfinite(rimg)
        assert np.mean(gv != rv) < 1e-3
        assert abs(valid - rvalid) < 1e-3 and valid == gv.mean()
        both = gv & rv
        d = np.abs(img[both] - rimg[both])
        assert np.max(d) < 2e-3, np.max(d)
        assert np.mean(d) < 2e-4
        # The high-pass did something (the image is not just the integrated dB).
        assert np.nanmedian(img) < 5.0


def test_decimated_highpass_and_normalise_match_the_reference() -> None:
    # σ = 4 m / 0.4 m = 10 cells: the blur runs on a 4×4-decimated grid (k ≤ σ/2.5; within
    # 0.1 dB ≈ 0.2 % of the 43 dB span of the exact one here: seen 0.093 max, 0.0084 mean; the
    # 2×2 grid of k ≤ σ/4 held 0.05 / 5e-3); ring normalisation and a floor on, no motion
    # compensation.
    cfg = PipelineConfig().with_overrides(
        imaging={"width_px": 160, "cell_m": 0.4, "normalise": True, "floor_db": -3.0, "motion_compensation": False, "match_scans": 2}
    )
    slam = _run(cfg, 3, seed=2)
    for out, (lin, mask, _wfr) in slam.scan_pairs:
        got = out.linear_power()
        both = (got > 0) & (mask > 0.5)
        assert np.mean((got > 0) != (mask > 0.5)) < 1e-3
        assert np.max(np.abs(10 * np.log10(got[both]) - 10 * np.log10(lin[both]))) < 1e-3
    for img, _valid, rimg, _rvalid in slam.image_pairs:
        both = np.isfinite(img) & np.isfinite(rimg)
        d = np.abs(img[both] - rimg[both])
        span = np.nanmax(rimg) - np.nanmin(rimg)
        assert np.nanmin(img) >= -3.0 - 1e-6
        assert span > 10.0
        assert np.mean(d) < 1e-2 and np.max(d) < 0.1, (np.mean(d), np.max(d), span)


def test_opencv_path_agrees_where_installed() -> None:
    pytest.importorskip("cv2")
    slam = _run(SMALL, 3, engine="cv2")
    for img, _valid, rimg, _rvalid in slam.image_pairs:
        both = np.isfinite(img) & np.isfinite(rimg)
        d = np.abs(img[both] - rimg[both])
        # OpenCV interpolates with 1/32-pixel weights: close, not equal.
        assert np.mean(d) < 0.02 and np.max(d) < 2.0, (np.mean(d), np.max(d))


def test_warp_rigid_against_scipy() -> None:
    rng = np.random.default_rng(8)
    img = rng.exponential(1.0, size=(90, 90)).astype(np.float32)
    for pose in ([3.2, -1.1, 0.3], [0.0, 0.0, 0.0], [-40.0, 12.0, -2.5], [0.0, 0.0, math.pi / 2]):
        got = warp_rigid(img, 0.7, pose)
        want = ref_warp(img, np.array(pose), 0.7)
        assert got.dtype == np.float32 and got.shape == img.shape
        assert np.max(np.abs(got - want)) < 1e-4


def test_bad_input_is_a_clear_error() -> None:
    r = np.arange(100) * 0.25 + 3.0
    stage = ImageStage(r, 360, 64, 1.0, highpass_sigma_m=4.0)
    az = np.arange(360) * (2 * math.pi / 360)
    p = np.zeros((360, 100), dtype=np.float32)
    rows = np.zeros((360, 3))
    with pytest.raises(InvalidInputError, match="width"):
        ImageStage(r, 360, 63, 1.0)
    with pytest.raises(InvalidInputError, match="range_m"):
        ImageStage(np.array([3.0, 3.1, 3.5]), 360, 64, 1.0)
    with pytest.raises(TypeError, match="power must be a numpy array of dtype float32"):
        stage.scan_image(az, p.astype(np.float64), (0, 0, 0), rows)
    with pytest.raises(ValueError, match=r"power must have shape \(360, 100\)"):
        stage.scan_image(az, np.ascontiguousarray(p[:, :50]), (0, 0, 0), rows)
    with pytest.raises(ValueError, match=r"world_from_radar_rows must have shape \(360, 3\)"):
        stage.scan_image(az, p, (0, 0, 0), rows[:10])
    bad = rows.copy()
    bad[7, 1] = np.nan
    with pytest.raises(InvalidInputError, match="world_from_radar_rows"):
        stage.scan_image(az, p, (0, 0, 0), bad)
    with pytest.raises(InvalidInputError, match="scans is empty"):
        stage.integrate([], (0, 0, 0))
    other = ImageStage(r, 360, 32, 1.0).scan_image(az, p, (0, 0, 0), rows)
    with pytest.raises(InvalidInputError, match="scans"):
        stage.integrate([other], (0, 0, 0))
    with pytest.raises(InvalidInputError, match="t_s"):
        stage.row_times(np.zeros(0), np.zeros(0))
    with pytest.raises(ValueError, match="3 values"):
        warp_rigid(np.zeros((4, 4), np.float32), 1.0, (0, 0))
    # A revolution with only empty rows gives an empty image, not an error.
    empty = stage.scan_image(az, np.full((360, 100), np.nan, np.float32), (0, 0, 0), rows)
    assert empty.valid_cells == 0
    img, valid = stage.integrate([empty], (0, 0, 0))
    assert valid == 0.0 and np.all(np.isnan(img))


def test_radar_frame_scan_images_match_the_reference(monkeypatch: pytest.MonkeyPatch) -> None:
    """``ImageStage(..., north_up=False)``: scan images in the radar frame at mid time (the
    layout before north-up), integrated by the per-cell gather warp; against the same
    reference drawn in that frame."""
    import functools

    import k2pi.pipeline

    monkeypatch.setattr(k2pi.pipeline, "ImageStage", functools.partial(ImageStage, north_up=False))
    slam = _run(SMALL, 3)
    assert not slam._image_stage_plan().north_up
    for out, (lin, mask, frame) in slam.scan_pairs:
        assert np.allclose(out.world_from_image, frame, atol=1e-9) and np.allclose(out.world_from_radar, frame, atol=1e-9)
        both = (out.linear_power() > 0) & (mask > 0.5)
        assert np.max(np.abs(10 * np.log10(out.linear_power()[both]) - 10 * np.log10(lin[both]))) < 1e-3
    for img, _valid, rimg, _rvalid in slam.image_pairs:
        both = np.isfinite(img) & np.isfinite(rimg)
        assert np.mean(np.isfinite(img) != np.isfinite(rimg)) < 1e-3
        d = np.abs(img[both] - rimg[both])
        assert np.max(d) < 2e-3 and np.mean(d) < 2e-4, (np.max(d), np.mean(d))
