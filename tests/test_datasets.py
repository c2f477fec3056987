"""Real-data loaders (Oxford Radar RobotCar, RADIATE, Navtech RAS6): decoding checked against
the layouts in each dataset's README, an independent numpy rendering, and bad files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from k2pi import InvalidInputError
from k2pi.datasets import (
    OXFORD_BIN_M,
    load_folder,
    load_oxford_folder,
    load_oxford_scan,
    load_radiate_folder,
    load_ras6_frame,
)

PIL = pytest.importorskip("PIL.Image")


def _png(path: Path) -> np.ndarray:
    with PIL.open(path) as im:
        return np.array(im)


def _oxford_dir(shared_data: Path) -> Path:
    return shared_data / "oxford-radar-robotcar-tiny" / "radar"


def test_oxford_decode(shared_data: Path) -> None:
    scans = load_oxford_folder(_oxford_dir(shared_data))
    assert len(scans) == 11
    for s in scans:
        assert s.power.shape == (400, 3768) and s.power.dtype == np.float32
        assert np.all(np.diff(s.t_s) >= 0)
        enc = s.metadata["encoder"].astype(int)
        assert enc[0] == 13 and np.all(np.diff(enc) == 14)  # README: 13, 27, 41, ... step 14
        assert np.allclose(np.mod(-s.azimuth_rad, 2 * np.pi), enc * 2 * np.pi / 5600)
        assert s.range_m[1] == pytest.approx(OXFORD_BIN_M)
    starts = np.array([s.t_s[0] for s in scans])
    assert np.all(np.diff(starts) > 0.2) and np.all(np.diff(starts) < 0.3)  # ~4 Hz
    # File names are the first azimuth's timestamp.
    first = int(Path(scans[3].metadata["file"]).stem) * 1e-6
    assert first - scans[0].metadata["t0_unix_s"] == pytest.approx(scans[3].t_s[0], abs=1e-6)


def test_oxford_cartesian_matches_independent_numpy(shared_data: Path) -> None:
    """Render straight from the PNG bytes with numpy (encoder counts, clockwise from forward;
    bins of 0.0438 m; bilinear with wrap) and compare with the k2pi plan."""
    png = sorted(_oxford_dir(shared_data).glob("*.png"))[4]
    raw = _png(png)
    enc = raw[:, 8:10].copy().view("<u2")[:, 0].astype(np.float64)
    power = raw[:, 11:].astype(np.float64)
    scan = load_oxford_scan(png)
    width, cell = 300, 1.0
    img = scan.plan(width, cell, frame="vehicle").apply(scan.power)
    # Cell centres: up = forward (x), right = vehicle right (−y).
    j, i = np.meshgrid(np.arange(width), np.arange(width))
    fwd = ((width - 1) / 2 - i) * cell
    right = (j - (width - 1) / 2) * cell
    r = np.hypot(fwd, right)
    cw = np.mod(np.arctan2(right, fwd), 2 * np.pi)  # clockwise from forward
    counts = cw / (2 * np.pi / 5600)
    k = np.mod((counts - enc[0]) / 14.0, 400)  # fractional row (rows 14 counts apart)
    k0 = np.floor(k).astype(int) % 400
    k1 = (k0 + 1) % 400
    wk = k - np.floor(k)
    g = r / 0.0438
    ok = g <= 3767
    g0 = np.clip(np.floor(g).astype(int), 0, 3766)
    wg = g - g0
    ref = (1 - wk) * ((1 - wg) * power[k0, g0] + wg * power[k0, g0 + 1]) + wk * (
        (1 - wg) * power[k1, g0] + wg * power[k1, g0 + 1]
    )
    ref = np.where(ok, ref, np.nan)
    assert np.array_equal(np.isnan(img), np.isnan(ref))
    assert np.nanmax(np.abs(img - ref)) < 0.02  # u8 values; weights quantised to 1/65535
    assert np.nanmean(img) > 5  # real returns, not an empty picture


def test_oxford_invalid_rows_are_dropped(tmp_path: Path, shared_data: Path) -> None:
    png = sorted(_oxford_dir(shared_data).glob("*.png"))[0]
    raw = _png(png)
    raw[100:104, 10] = 0  # four rows flagged invalid
    bad = tmp_path / png.name
    PIL.fromarray(raw).save(bad)
    scan = load_oxford_scan(bad)
    assert scan.azimuths == 396 and list(scan.metadata["dropped_rows"]) == [100, 101, 102, 103]
    img = scan.plan(200, 1.0).apply(scan.power)
    # The wedge of the lost rows (clockwise 99·0.9°.. 104·0.9° from forward) is empty.
    j, i = np.meshgrid(np.arange(200), np.arange(200))
    fwd, right = (99.5 - i), (j - 99.5)
    cw = np.degrees(np.mod(np.arctan2(right, fwd), 2 * np.pi))
    enc_deg = lambda row: (13 + 14 * row) * 360 / 5600
    wedge = (cw > enc_deg(99) + 0.05) & (cw < enc_deg(104) - 0.05) & (np.hypot(fwd, right) < 90)
    assert wedge.sum() > 100 and np.all(np.isnan(img[wedge]))


def test_radiate_decode(shared_data: Path) -> None:
    scans = load_radiate_folder(shared_data / "radiate-tiny-foggy")
    assert len(scans) == 18
    for s in scans:
        assert s.power.shape == (400, 576)
        assert np.all(np.diff(s.t_s) > 0)
        assert s.range_m[-1] == pytest.approx(575 * 100 / 576)
        assert s.metadata["azimuth_times"] == "synthesised"
    # Column 0 = straight ahead; clockwise 0.9° per column -> θ = −0.9°·k.
    assert scans[0].azimuth_rad[0] == 0.0
    assert scans[0].azimuth_rad[1] == pytest.approx(-np.radians(0.9))
    # The decoded power equals the transposed image.
    raw = _png(shared_data / "radiate-tiny-foggy" / "Navtech_Polar" / "000005.png")
    assert np.array_equal(scans[4].power, raw.T.astype(np.float32))
    starts = np.array([s.t_s[0] for s in scans])
    assert np.all(np.diff(starts) > 0.2) and np.all(np.diff(starts) < 0.3)


def test_ras6_decode(shared_data: Path) -> None:
    png = shared_data / "navtech-ras6-single-frame" / "1733239501859565_test_frame.png"
    s = load_ras6_frame(png)
    assert s.power.shape == (400, 6848)
    assert np.all(np.diff(s.t_s) > 0) and 0.24 < s.t_s[-1] < 0.26  # one revolution = 249 ms
    enc = s.metadata["encoder"].astype(int)
    assert list(enc[:3]) == [7, 21, 35] and np.all(np.diff(enc) == 14)
    chirp = s.metadata["chirp_up"]
    assert not chirp[0] and chirp[1] and np.all(chirp[::2] != chirp[1::2])  # alternates
    assert s.range_m[0] == pytest.approx(-0.31) and s.range_m[1] - s.range_m[0] == pytest.approx(0.0438)
    assert s.metadata["t0_unix_s"] == pytest.approx(1733239501.859565)
    img = s.plan(256, 2.0, gate_min_m=2.0).apply(s.power)
    assert np.isfinite(img).mean() > 0.5


def test_load_folder_detects_layouts(shared_data: Path) -> None:
    assert len(load_folder(shared_data / "oxford-radar-robotcar-tiny")) == 11
    assert len(load_folder(shared_data / "radiate-tiny-foggy")) == 18
    assert load_folder(shared_data / "navtech-ras6-single-frame")[0].bins == 6848


def test_bad_files(tmp_path: Path, shared_data: Path) -> None:
    good = sorted(_oxford_dir(shared_data).glob("*.png"))[0]
    truncated = tmp_path / "truncated.png"
    truncated.write_bytes(good.read_bytes()[:20000])
    with pytest.raises(InvalidInputError, match="truncated.png"):
        load_oxford_scan(truncated)
    garbage = tmp_path / "garbage.png"
    garbage.write_bytes(b"not a png at all" * 10)
    with pytest.raises(InvalidInputError, match="corrupt|not a readable"):
        load_oxford_scan(garbage)
    small = tmp_path / "small.png"
    PIL.fromarray(np.zeros((400, 100), np.uint8)).save(small)
    with pytest.raises(InvalidInputError, match=r"\(azimuths, 3779\)"):
        load_oxford_scan(small)
    rgb = tmp_path / "rgb.png"
    PIL.fromarray(np.zeros((400, 3779, 3), np.uint8)).save(rgb)
    with pytest.raises(InvalidInputError, match="greyscale"):
        load_oxford_scan(rgb)
    raw = _png(good)
    raw[[50, 51], :8] = raw[[51, 50], :8]  # swap two timestamps
    back = tmp_path / "back.png"
    PIL.fromarray(raw).save(back)
    with pytest.raises(InvalidInputError, match="backwards"):
        load_oxford_scan(back)
    with pytest.raises(InvalidInputError, match="no such file"):
        load_oxford_scan(tmp_path / "missing.png")
    with pytest.raises(InvalidInputError, match="RADIATE"):
        from k2pi.datasets import load_radiate_scan

        load_radiate_scan(small, 0.0)


def test_cli_image_writes_figures(tmp_path: Path, shared_data: Path) -> None:
    pytest.importorskip("matplotlib")
    from k2pi.cli import main

    out = tmp_path / "figs"
    rc = main(["image", str(shared_data / "oxford-radar-robotcar-tiny"), "--out", str(out), "--width", "256", "--scans", "4"])
    assert rc == 0
    for name in ("ppi.png", "cartesian.png", "integrated.png"):
        h, w = _png(out / name).shape[:2]
        assert w > 400 and h > 400
    assert main(["image", str(tmp_path / "nothing"), "--out", str(out)]) == 2  # clear error, exit 2
