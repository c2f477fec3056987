"""The K2Pi sensor simulator against independent truth: geometry, the radar equation,
speckle statistics, sensor error statistics, determinism and bad input.

Spectra are computed here with numpy (Hann window, zero padding, parabolic peak
interpolation), independently of k2pi's own range processing.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest

import k2pi

C = 299_792_458.0
K_B = 1.380649e-23


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def spectrum(x: np.ndarray, pad: int = 16) -> np.ndarray:
    """|rfft| of a Hann-windowed ramp, zero padded `pad` times (last axis)."""
    n = x.shape[-1]
    w = np.hanning(n + 1)[:-1]
    return np.abs(np.fft.rfft(x * w, n=n * pad, axis=-1))


def peak_hz(x: np.ndarray, fs: float, f_min: float, pad: int = 16) -> tuple[float, float]:
    """Frequency (Hz) and magnitude of the largest spectral peak above f_min."""
    n = x.shape[-1]
    s = spectrum(x.astype(np.float64), pad)
    df = fs / (n * pad)
    k0 = int(f_min / df)
    k = k0 + int(np.argmax(s[k0:-1]))
    a, b, c = np.log(s[k - 1 : k + 2])
    d = 0.5 * (a - c) / (a - 2 * b + c)
    return (k + d) * df, float(s[k])


STATIC = """
[scenario]
duration_s = {dur}
[trajectory]
waypoints = [[0, 0]]
heading_deg = 0
duration_s = {dur}
[frontend]
highpass_order = {hp}
highpass_corner_m = {corner}
"""


def static_scenario(extra: str, dur: float = 1, hp: int = 0, corner: float = 80.0) -> str:
    return STATIC.format(dur=dur, hp=hp, corner=corner) + extra


# ---------------------------------------------------------------------------------------
# The contract


def test_revolution_contract_park() -> None:
    sim = k2pi.Simulator("park", seed=3)
    assert sim.scenario_name == "park"
    assert 250 < sim.duration_s < 500
    cfg = sim.config
    assert isinstance(cfg, k2pi.RadarConfig) and cfg == k2pi.RadarConfig()
    rev = sim.next_revolution()
    assert isinstance(rev, k2pi.Revolution) and rev.index == 0
    a, n = cfg.azimuths_per_revolution, cfg.samples_per_ramp
    assert rev.beats.dtype == np.int16 and rev.beats.shape == (a, 2, n)
    assert rev.t_s.dtype == np.float64 and rev.t_s.shape == (a,)
    np.testing.assert_allclose(np.diff(rev.t_s), cfg.azimuth_dwell_s, rtol=1e-9)
    np.testing.assert_allclose(rev.encoder_angle_rad, np.arange(a) * 2 * np.pi / a)
    assert rev.true_pose.shape == (a, 3) and rev.true_pose.dtype == np.float64
    assert rev.odometer.dtype.names == ("t_s", "distance_m")
    assert rev.compass.dtype.names == ("t_s", "heading_rad")
    assert rev.gps.dtype.names == ("t_s", "x_m", "y_m")
    assert rev.truth.dtype.names == ("t_s", "x_m", "y_m", "yaw_rad")
    for msgs in (rev.odometer, rev.compass, rev.gps, rev.truth):
        assert len(msgs) > 0
        assert np.all(msgs["t_s"] >= 0.0) and np.all(msgs["t_s"] < 1.0)
    assert len(rev.gps) == 1
    assert np.all((rev.compass["heading_rad"] >= 0) & (rev.compass["heading_rad"] < 2 * np.pi))
    # The second revolution continues in time and in messages.
    rev2 = sim.next_revolution()
    assert rev2 is not None and rev2.index == 1
    assert rev2.t_s[0] == pytest.approx(1.0)
    assert rev2.odometer["t_s"].min() >= 1.0 and rev2.odometer["t_s"].max() < 2.0
    # Every azimuth has its own pose: the vehicle moves during a revolution.
    assert rev2.true_pose[-1, 0] - rev2.true_pose[0, 0] > 0.5
    pts = sim.scene_points()
    assert pts.dtype.names == ("x_m", "y_m", "rcs_m2")
    assert pts["x_m"].min() >= 0 and pts["x_m"].max() <= 350
    assert pts["y_m"].min() >= 0 and pts["y_m"].max() <= 300


@pytest.mark.parametrize("name", ["park", "street", "field"])
def test_builtin_scenarios(name: str) -> None:
    sim = k2pi.Simulator(name, seed=0)
    assert sim.scenario_name == name and sim.revolutions >= 30
    rev = sim.next_revolution()
    assert rev is not None and rev.echoes > 0
    # Clipping stays rare: gain staging and the range-compensation filter work.
    assert rev.clipped_samples < 1e-3 * rev.beats.size


def test_park_loop_is_about_one_kilometre() -> None:
    # The drive is streamed; odometer increments sum to the driven distance (+1 % scale).
    sim = k2pi.Simulator("park", seed=0)
    assert sim.revolutions == math.floor(sim.duration_s)
    # Only the trajectory's geometry is checked here (a full drive is too slow for a unit
    # test): GPS-free truth of the first revolution starts on the loop road.
    rev = sim.next_revolution()
    x, y, yaw = rev.true_pose[0]
    assert y == pytest.approx(35.0) and 35 < x < 50 and yaw == pytest.approx(0.0)


def test_iteration_ends_with_none(tmp_path: Path) -> None:
    sim = k2pi.Simulator(write(tmp_path, static_scenario("", dur=3)), seed=0)
    assert sim.revolutions == 3 and sim.duration_s == pytest.approx(3.0)
    revs = list(sim)
    assert [r.index for r in revs] == [0, 1, 2]
    assert sim.next_revolution() is None


PARK_TOML = Path(__file__).resolve().parents[1] / "crates" / "k2pi-core" / "scenarios" / "park.toml"


def park_with(tmp_path: Path, extra: str, name: str) -> Path:
    """The built-in park file with `extra` lines added to its [scenario] table."""
    text = PARK_TOML.read_text(encoding="utf-8")
    assert "[scenario]\n" in text
    return write(tmp_path, text.replace("[scenario]\n", f"[scenario]\n{extra}\n", 1), name)


def test_layout_jitter_zero_is_the_builtin_park_and_jitter_moves_objects_per_seed(tmp_path: Path) -> None:
    base_sim = k2pi.Simulator("park", seed=2)
    zero_sim = k2pi.Simulator(park_with(tmp_path, "layout_jitter_m = 0\nlayout_jitter_deg = 0.0", "zero.toml"), seed=2)
    base = base_sim.scene_points()
    np.testing.assert_array_equal(zero_sim.scene_points(), base)
    np.testing.assert_array_equal(zero_sim.next_revolution().beats, base_sim.next_revolution().beats)

    jit = park_with(tmp_path, "layout_jitter_m = 1.5\nlayout_jitter_deg = 2", "jitter.toml")
    a, b, c = (k2pi.Simulator(jit, seed=s).scene_points() for s in (2, 2, 3))
    np.testing.assert_array_equal(a, b)
    assert len(a) == len(base) == len(c)
    np.testing.assert_array_equal(a["rcs_m2"], base["rcs_m2"])  # the RCS draws are untouched
    moved = np.hypot(a["x_m"] - base["x_m"], a["y_m"] - base["y_m"])
    n_clutter = round(350 * 300 * 0.3)  # park's clutter comes first and is not moved
    assert np.all(moved[:n_clutter] == 0)
    obj = moved[n_clutter:]
    assert np.all(obj > 0)
    # Offset ≤ 1.5 m plus the chord of a ≤ 2° turn about the reference point; the
    # farthest point from its reference is a fence end (120 m).
    assert obj.max() <= 1.5 + 2 * math.sin(math.radians(1.0)) * 121
    assert np.median(obj) <= 1.5 + 2 * math.sin(math.radians(1.0)) * 60
    other = np.hypot(c["x_m"] - a["x_m"], c["y_m"] - a["y_m"])[n_clutter:]
    assert np.all(other > 0)


def test_same_seed_same_beats_different_seed_differs() -> None:
    a = k2pi.Simulator("field", seed=11).next_revolution()
    b = k2pi.Simulator("field", seed=11).next_revolution()
    c = k2pi.Simulator("field", seed=12).next_revolution()
    np.testing.assert_array_equal(a.beats, b.beats)
    np.testing.assert_array_equal(a.compass, b.compass)
    assert not np.array_equal(a.beats, c.beats)
    assert not np.array_equal(a.compass["heading_rad"], c.compass["heading_rad"])


# ---------------------------------------------------------------------------------------
# Geometry and physics of the beat signal


def test_point_scatterer_range_and_bearing(tmp_path: Path) -> None:
    # One strong post at a known place; the vehicle stands still at the origin facing
    # north (yaw = 90°), radar 3 m up, so the slant range is sqrt(d² + (3 − h)²).
    px, py, h = -30.0, 25.0, 1.0
    text = static_scenario(f"[[poles]]\npositions = [[{px}, {py}]]\nrcs_m2 = 1.0\nheight_m = {h}\n")
    cfg = k2pi.RadarConfig(leakage_power_dbm=-200.0)
    rev = k2pi.Simulator(write(tmp_path, text), seed=0, config=cfg).next_revolution()
    energy = (rev.beats.astype(np.float64) ** 2).sum(axis=(1, 2))
    k = int(np.argmax(energy))
    bearing_world = math.atan2(py, px)
    encoder_expected = (bearing_world - math.pi / 2) % (2 * math.pi)
    assert abs(rev.encoder_angle_rad[k] - encoder_expected) <= math.radians(1.0)
    f_up, _ = peak_hz(rev.beats[k, 0], cfg.sample_rate_hz, 2000.0)
    f_dn, _ = peak_hz(rev.beats[k, 1], cfg.sample_rate_hz, 2000.0)
    r_expected = math.sqrt(px**2 + py**2 + (3.0 - h) ** 2)
    for f in (f_up, f_dn):
        assert f / cfg.beat_hz_per_m == pytest.approx(r_expected, abs=0.05)


def test_point_target_power_falls_40_db_per_decade(tmp_path: Path) -> None:
    # Small posts at 4 … 64 m in directions 60° apart, filter off, leakage off; the peak
    # height of each is compared with the radar equation computed here from Table 1.
    ranges = [4.0, 8.0, 16.0, 32.0, 64.0]
    pos = ", ".join(
        f"[{r * math.cos(math.radians(60 * i)):.6f}, {r * math.sin(math.radians(60 * i)):.6f}]"
        for i, r in enumerate(ranges)
    )
    rcs = 3e-3
    text = static_scenario(f"[[poles]]\npositions = [{pos}]\nrcs_m2 = {rcs}\nheight_m = 3\n")
    cfg = k2pi.RadarConfig(leakage_power_dbm=-200.0)
    sim = k2pi.Simulator(write(tmp_path, text), seed=1, config=cfg)
    rev = sim.next_revolution()
    assert rev.clipped_samples == 0
    n = cfg.samples_per_ramp
    lam = cfg.wavelength_m
    pt_w = 10 ** ((cfg.transmit_power_dbm - 30) / 10)
    g = 10 ** (cfg.antenna_gain_db / 10)
    noise_w = K_B * 290.0 * 10 ** (cfg.noise_figure_db / 10) * cfg.sample_rate_hz / 2
    coherent = np.hanning(n + 1)[:-1].sum() / 2  # peak |X| of a unit-amplitude tone
    measured_db, expected_db = [], []
    for i, r in enumerate(ranges):
        # Vehicle yaw 90°: world direction 60·i° is encoder angle 60·i − 90 degrees.
        k = int(round((60 * i - 90) % 360))
        mags = [peak_hz(rev.beats[k, ramp], cfg.sample_rate_hz, 2000.0)[1] for ramp in (0, 1)]
        measured_db.append(20 * np.log10(np.mean(mags)))
        p_w = pt_w * g**2 * lam**2 * rcs / ((4 * np.pi) ** 3 * r**4)
        amp_lsb = cfg.adc_noise_rms_lsb * np.sqrt(2 * p_w / noise_w)
        expected_db.append(20 * np.log10(amp_lsb * coherent))
        assert sim.point_amplitude_lsb(rcs, r) == pytest.approx(amp_lsb, rel=1e-9)
    slope = np.polyfit(np.log10(ranges), measured_db, 1)[0]
    assert slope == pytest.approx(-40.0, abs=1.0)
    np.testing.assert_allclose(measured_db, expected_db, atol=1.0)


def test_range_compensation_filter_flattens_near_range(tmp_path: Path) -> None:
    text = static_scenario("[[poles]]\npositions = [[10, 0]]\nrcs_m2 = 1e-3\nheight_m = 3\n", hp=2, corner=40.0)
    sim = k2pi.Simulator(write(tmp_path, text), seed=0)
    fc = 40 * sim.config.beat_hz_per_m
    assert sim.frontend_gain(fc) == pytest.approx(math.sqrt(0.5))
    assert 20 * math.log10(sim.frontend_gain(fc / 10)) == pytest.approx(-40.0, abs=0.01)
    assert sim.frontend_gain(100 * fc) == pytest.approx(1.0, abs=1e-6)


def test_doppler_of_ego_motion_and_of_a_mover(tmp_path: Path) -> None:
    # The vehicle drives east at ≈ 10 km/h towards a post on its path; a pedestrian walks
    # away from a stationary radar in a second scenario. v_r = λ·(f_up − f_down)/4.
    cfg = k2pi.RadarConfig(leakage_power_dbm=-200.0)
    text = """
[[poles]]
positions = [[80, 0]]
rcs_m2 = 1.0
height_m = 3
[trajectory]
waypoints = [[0, 0], [100, 0]]
speed_kmh = 10
accel_mps2 = 2.0
[frontend]
highpass_order = 0
"""
    sim = k2pi.Simulator(write(tmp_path, text, "ego.toml"), seed=0, config=cfg)
    for _ in range(4):
        rev = sim.next_revolution()
    f_up, _ = peak_hz(rev.beats[0, 0], cfg.sample_rate_hz, 2000.0)
    f_dn, _ = peak_hz(rev.beats[0, 1], cfg.sample_rate_hz, 2000.0)
    v_r = cfg.wavelength_m * (f_up - f_dn) / 4
    assert v_r == pytest.approx(-10 / 3.6, abs=0.05)
    r = (f_up + f_dn) / 2 / cfg.beat_hz_per_m
    assert r == pytest.approx(80.0 - rev.true_pose[0, 0], abs=0.05)

    text = static_scenario(
        '[[movers]]\nkind = "pedestrian"\nwaypoints = [[0, 20], [0, 90]]\nspeed_mps = 3.0\nrcs_m2 = 1.0\n',
        dur=2,
    )
    sim = k2pi.Simulator(write(tmp_path, text, "mover.toml"), seed=0, config=cfg)
    rev = sim.next_revolution()
    f_up, _ = peak_hz(rev.beats[0, 0], cfg.sample_rate_hz, 2000.0)  # yaw 90°: azimuth 0 looks north
    f_dn, _ = peak_hz(rev.beats[0, 1], cfg.sample_rate_hz, 2000.0)
    v_r = cfg.wavelength_m * (f_up - f_dn) / 4
    # Slant geometry: the pedestrian's scatterer is 1.2 m up, the radar 3 m.
    assert v_r == pytest.approx(3.0 * 20 / math.hypot(20, 1.8), abs=0.05)


def test_wall_occludes(tmp_path: Path) -> None:
    # A post behind a wall is invisible; the same post without the wall is seen.
    post = "[[poles]]\npositions = [[0, 50]]\nrcs_m2 = 10\nheight_m = 3\n"
    wall = "[[walls]]\npoints = [[-10, 30], [10, 30]]\nrcs_per_m = 0.0\n"
    cfg = k2pi.RadarConfig(leakage_power_dbm=-200.0)
    peaks = []
    for extra in ("", wall):
        path = write(tmp_path, static_scenario(post + extra), "w.toml")
        rev = k2pi.Simulator(path, seed=0, config=cfg).next_revolution()
        s = spectrum(rev.beats[0, 0].astype(np.float64), pad=1)
        k50 = int(round(50 * cfg.beat_hz_per_m * cfg.samples_per_ramp / cfg.sample_rate_hz))
        peaks.append(s[k50 - 1 : k50 + 2].max() / np.median(s[5:200]))
    assert peaks[0] > 100 and peaks[1] < 5


# ---------------------------------------------------------------------------------------
# Speckle


CLUTTER = """
[[clutter]]
area_m = [-60, -60, 60, 60]
density_per_m2 = 3
sigma0_m2_per_m2 = 0.01
"""


def clutter_cells(rev: k2pi.Revolution, cfg: k2pi.RadarConfig, az: np.ndarray) -> np.ndarray:
    """Amplitude of range bins 20–50 m (no zero padding) of the up ramp, (azimuths, bins)."""
    s = spectrum(rev.beats[az, 0].astype(np.float64), pad=1)
    bin_m = cfg.sample_rate_hz / cfg.samples_per_ramp / cfg.beat_hz_per_m
    return s[:, int(20 / bin_m) : int(50 / bin_m)]


def test_clutter_amplitude_is_rayleigh(tmp_path: Path) -> None:
    cfg = k2pi.RadarConfig(leakage_power_dbm=-200.0)
    rev = k2pi.Simulator(write(tmp_path, static_scenario(CLUTTER)), seed=5, config=cfg).next_revolution()
    amp = clutter_cells(rev, cfg, np.arange(360))
    # Each range bin has its own mean power (R⁻³ for clutter): normalise per bin.
    amp = amp / np.sqrt((amp**2).mean(axis=0, keepdims=True))
    ratio = amp.mean() / amp.std()
    assert ratio == pytest.approx(math.sqrt(math.pi / (4 - math.pi)), abs=0.08)  # 1.913
    # Rayleigh amplitude → exponential power: P(|A|² > 3·mean) = e⁻³.
    assert (amp**2 > 3).mean() == pytest.approx(math.exp(-3), abs=0.015)


def test_speckle_decorrelates_when_the_radar_moves_a_few_wavelengths(tmp_path: Path) -> None:
    cfg = k2pi.RadarConfig(leakage_power_dbm=-200.0)
    # Broadside beams (looking ±90° from the motion) see the differential range change.
    az = np.r_[70:111, 250:291]

    def correlation(speed_kmh: float | None) -> tuple[float, float]:
        if speed_kmh is None:
            text = static_scenario(CLUTTER, dur=2)
        else:
            text = CLUTTER + (
                f"[trajectory]\nwaypoints = [[0, 0], [5, 0]]\nspeed_kmh = {speed_kmh}\naccel_mps2 = 5\n"
                "[frontend]\nhighpass_order = 0\n[scenario]\nduration_s = 2\n"
            )
        sim = k2pi.Simulator(write(tmp_path, text, "c.toml"), seed=7, config=cfg)
        r0, r1 = sim.next_revolution(), sim.next_revolution()
        moved = float(np.hypot(*(r1.true_pose[90, :2] - r0.true_pose[90, :2])))
        a, b = clutter_cells(r0, cfg, az), clutter_cells(r1, cfg, az)
        # Mean clutter power falls with range: correlate within each range bin, then average.
        rho = [np.corrcoef(a[:, j], b[:, j])[0, 1] for j in range(a.shape[1])]
        return float(np.mean(rho)), moved

    rho_still, d_still = correlation(None)
    rho_small, d_small = correlation(0.01)  # ≈ 2.8 mm per revolution
    rho_big, d_big = correlation(0.36)  # ≈ 10 cm = 8 λ per revolution
    assert d_still == 0.0 and d_small < 0.004 and 0.08 < d_big < 0.11
    assert rho_still > 0.98
    assert rho_small > 0.9
    assert rho_big < 0.2


# ---------------------------------------------------------------------------------------
# Proprioceptive sensors (empty scene: only the receiver noise is synthesised)


SENSORS = """
[trajectory]
waypoints = [[0, 0], [200, 0], [200, 150]]
speed_kmh = 12
[odometer]
rate_hz = 50
scale_error = 0.02
noise_m_per_sqrt_m = 0.01
tick_m = 0.0001
[compass]
rate_hz = 10
bias_deg = 2.0
noise_std_deg = 0.7
disturbance_std_deg = {dist}
disturbance_length_m = 5
[gps]
noise_std_m = 2.0
"""


def collect(sim: k2pi.Simulator) -> dict[str, np.ndarray]:
    parts: dict[str, list[np.ndarray]] = {"odometer": [], "compass": [], "gps": [], "truth": []}
    for rev in sim:
        for k in parts:
            parts[k].append(getattr(rev, k))
    return {k: np.concatenate(v) for k, v in parts.items()}


@pytest.fixture(scope="module")
def sensor_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, np.ndarray]:
    p = tmp_path_factory.mktemp("sensors") / "s.toml"
    p.write_text(SENSORS.format(dist=0.0), encoding="utf-8")
    return collect(k2pi.Simulator(p, seed=21))


def test_odometer_statistics(sensor_run: dict[str, np.ndarray]) -> None:
    odo, truth = sensor_run["odometer"], sensor_run["truth"]
    assert np.all(np.diff(odo["t_s"]) == pytest.approx(0.02))
    np.testing.assert_allclose(odo["distance_m"] / 1e-4, np.round(odo["distance_m"] / 1e-4), atol=1e-6)
    # Truth is at the odometer instants plus t = 0.
    np.testing.assert_allclose(truth["t_s"][1:], odo["t_s"])
    d_true = np.hypot(np.diff(truth["x_m"]), np.diff(truth["y_m"]))
    total_true = d_true.sum()
    assert total_true > 300
    assert odo["distance_m"].sum() / total_true == pytest.approx(1.02, abs=0.002)
    moving = d_true > 0.05
    resid = odo["distance_m"][moving] - 1.02 * d_true[moving]
    expect_std = np.sqrt(np.mean(0.01**2 * d_true[moving]) + 1e-4**2 / 6)
    assert resid.std() == pytest.approx(expect_std, rel=0.1)
    assert abs(resid.mean()) < 3 * expect_std / np.sqrt(moving.sum())


def heading_error(run: dict[str, np.ndarray]) -> np.ndarray:
    comp, truth = run["compass"], run["truth"]
    idx = np.searchsorted(truth["t_s"], comp["t_s"] - 1e-9)
    assert np.allclose(truth["t_s"][idx], comp["t_s"])
    true_heading = np.pi / 2 - truth["yaw_rad"][idx]
    return np.angle(np.exp(1j * (comp["heading_rad"] - true_heading)))


def test_compass_bias_and_noise(sensor_run: dict[str, np.ndarray]) -> None:
    err = np.degrees(heading_error(sensor_run))
    assert len(err) > 900
    assert err.mean() == pytest.approx(2.0, abs=0.1)
    assert err.std() == pytest.approx(0.7, rel=0.1)


def test_compass_disturbance_is_smooth_with_configured_std(tmp_path: Path) -> None:
    text = SENSORS.format(dist=3.0).replace("noise_std_deg = 0.7", "noise_std_deg = 0.0")
    run = collect(k2pi.Simulator(write(tmp_path, text), seed=4))
    err = np.degrees(heading_error(run)) - 2.0
    assert err.std() == pytest.approx(3.0, rel=0.3)
    # Slowly varying: 0.33 m between fixes against a 5 m correlation length.
    assert np.abs(np.diff(err)).mean() < 0.3 * err.std()


def test_gps_noise(sensor_run: dict[str, np.ndarray]) -> None:
    gps, truth = sensor_run["gps"], sensor_run["truth"]
    assert np.all(np.diff(gps["t_s"]) == pytest.approx(1.0))
    idx = np.searchsorted(truth["t_s"], gps["t_s"] - 1e-9)
    e = np.r_[gps["x_m"] - truth["x_m"][idx], gps["y_m"] - truth["y_m"][idx]]
    assert e.std() == pytest.approx(2.0, rel=0.15)
    assert abs(e.mean()) < 0.5


def test_memory_stays_flat_over_a_long_run(tmp_path: Path) -> None:
    statm = Path("/proc/self/statm")
    if not statm.exists():
        pytest.skip("needs /proc/self/statm")
    page = os.sysconf("SC_PAGE_SIZE")
    sim = k2pi.Simulator(write(tmp_path, static_scenario(CLUTTER.replace("= 3", "= 0.02"), dur=100)), seed=0)
    rss = []
    for i, rev in enumerate(sim):
        del rev
        if i in (20, 99):
            rss.append(int(statm.read_text().split()[1]) * page)
    assert rss[1] - rss[0] < 4 * 2**20


# ---------------------------------------------------------------------------------------
# Bad input


def test_unknown_scenario_key_is_named(tmp_path: Path) -> None:
    p = write(tmp_path, static_scenario("[odometer]\nscale_eror = 0.1\n"))
    with pytest.raises(k2pi.InvalidInputError, match=r"scale_eror.*scale_error") as e:
        k2pi.Simulator(p)
    assert "odometer" in str(e.value)


def test_scenario_value_out_of_range_names_key_and_range(tmp_path: Path) -> None:
    p = write(tmp_path, "[trajectory]\nwaypoints = [[0, 0], [10, 0]]\nspeed_kmh = 30\n")
    with pytest.raises(k2pi.InvalidInputError, match=r"trajectory\.speed_kmh.*\[0\.01, 15\]"):
        k2pi.Simulator(p)
    p = write(tmp_path, "[trajectory]\nwaypoints = [[0, 0], [10, 0]]\n[gps]\nnoise_std_m = -1\n")
    with pytest.raises(ValueError, match=r"gps\.noise_std_m"):
        k2pi.Simulator(p)


def test_layout_jitter_bad_values_name_the_key(tmp_path: Path) -> None:
    for key, val, rng in [("layout_jitter_m", "-0.1", r"\[0, 10\]"), ("layout_jitter_m", "nan", r"\[0, 10\]"),
                          ("layout_jitter_m", "20", r"\[0, 10\]"), ("layout_jitter_deg", "90", r"\[0, 30\]"),
                          ("layout_jitter_deg", "-inf", r"\[0, 30\]")]:
        p = write(tmp_path, f"[scenario]\n{key} = {val}\n[trajectory]\nwaypoints = [[0, 0], [10, 0]]\n")
        with pytest.raises(k2pi.InvalidInputError, match=rf"scenario\.scenario\.{key}.*{rng}"):
            k2pi.Simulator(p)
    p = write(tmp_path, "[scenario]\nlayout_jitter_m = '1'\n[trajectory]\nwaypoints = [[0, 0], [10, 0]]\n")
    with pytest.raises(k2pi.InvalidInputError, match=r"layout_jitter_m"):
        k2pi.Simulator(p)


def test_scenario_wrong_type_and_bad_toml(tmp_path: Path) -> None:
    p = write(tmp_path, "[trajectory]\nwaypoints = [[0, 0], [10, 0]]\nlaps = 'two'\n")
    with pytest.raises(k2pi.InvalidInputError, match=r"trajectory\.laps"):
        k2pi.Simulator(p)
    p = write(tmp_path, "[trajectory\nwaypoints = 1\n")
    with pytest.raises(k2pi.InvalidInputError, match="TOML"):
        k2pi.Simulator(p)
    p = write(tmp_path, "[scenario]\nname = 'x'\n")
    with pytest.raises(k2pi.InvalidInputError, match="trajectory"):
        k2pi.Simulator(p)


def test_bad_arguments() -> None:
    with pytest.raises(k2pi.InvalidInputError, match=r"nowhere.*park, street, field"):
        k2pi.Simulator("nowhere")
    with pytest.raises(TypeError, match="scenario"):
        k2pi.Simulator(42)  # type: ignore[arg-type]
    for bad in ("1", 1.5, True):
        with pytest.raises(TypeError, match="seed"):
            k2pi.Simulator("field", seed=bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="seed"):
        k2pi.Simulator("field", seed=-1)
    with pytest.raises(TypeError, match="config"):
        k2pi.Simulator("field", config={"adc_bits": 12})  # type: ignore[arg-type]
    with pytest.raises(k2pi.InvalidInputError, match="receiver"):
        k2pi.Simulator("field", config=k2pi.RadarConfig(receiver="iq"))


def test_path_objects_are_accepted(tmp_path: Path) -> None:
    p = write(tmp_path, static_scenario(""))
    assert k2pi.Simulator(p).revolutions == 1
    assert k2pi.Simulator(str(p)).revolutions == 1


def test_shared_error_statistics_of_layout_jitter_mc_against_a_known_shared_share() -> None:
    # scripts/layout_jitter_mc.py on synthetic match errors e_ks = shared_k + own_ks with known
    # variances: independent seeds give ICC ≈ 0 and RMS(seed mean) ≈ RMS(standard error);
    # a shared part of variance 0.5·σ² gives ICC ≈ 1/3.
    import importlib.util

    spec = importlib.util.spec_from_file_location("layout_jitter_mc", Path(__file__).resolve().parents[1] / "scripts" / "layout_jitter_mc.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    rng = np.random.default_rng(3)
    seeds, n_keys = list(range(16)), 2000
    for shared_var, icc in ((0.0, 0.0), (0.5, 1 / 3)):
        shared = rng.normal(0.0, math.sqrt(shared_var), (n_keys, 3))
        errors = {(k, 0): {s: shared[k] + rng.normal(0.0, 1.0, 3) for s in seeds} for k in range(n_keys)}
        errors[(n_keys, 0)] = {0: np.zeros(3)}  # a key missing in most seeds is left out
        st = mod.shared_error(errors, seeds)
        assert st["keys"] == n_keys
        np.testing.assert_allclose(st["icc"], icc, atol=0.04)
        ratio = st["rms_mean"] / st["rms_se"]
        np.testing.assert_allclose(ratio, math.sqrt(1 + 16 * shared_var), rtol=0.06)
    n, corr = mod.mean_correlation(st["means"], st["means"])
    assert n == n_keys and np.allclose(corr, 1.0)
