"""Bounded memory over long runs (issue 5 §4): with a step log and a ``keep_results`` window
the pipeline keeps no per-revolution store that grows, the outputs written from the streamed
log equal the in-memory ones exactly, and a run killed part-way leaves every revolution it
computed readable. Deterministic: lengths of every container and tracemalloc byte counts,
no timing."""

from __future__ import annotations

import collections
import json
import math
import signal
import subprocess
import sys
import textwrap
import tracemalloc
from pathlib import Path

import k2pi
import numpy as np
import pytest
from k2pi.errors import InvalidInputError

pytestmark = pytest.mark.skipif(
    not all(hasattr(k2pi, n) for n in ("Simulator", "RangeProcessor", "TrajectoryEkf")),
    reason="needs the simulator, the range processor and the EKF built in")

N_FULL = 24  # revolutions of the simulated park drive (4 landmark frames, ~30 accepted matches)


@pytest.fixture(scope="module")
def park_revs():
    sim = k2pi.Simulator("park", seed=0)
    return sim.config, [sim.next_revolution() for _ in range(N_FULL)]


def _results_equal(a, b) -> None:
    assert a.revolution == b.revolution and a.t_s == b.t_s
    for f in ("pose", "covariance", "dead_reckoning"):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
        assert getattr(a, f).dtype == getattr(b, f).dtype == np.float64
    assert (a.true_pose is None) == (b.true_pose is None)
    if a.true_pose is not None:
        assert np.array_equal(a.true_pose, b.true_pose)
    assert a.matches == b.matches and a.new_frame == b.new_frame and a.skipped == b.skipped
    assert a.anchor == b.anchor
    for f in ("relative", "relative_covariance"):
        x, y = getattr(a, f), getattr(b, f)
        assert (x is None) == (y is None), f
        if x is not None:
            assert np.array_equal(x, y) and y.dtype == np.float64, f


def test_outputs_from_the_step_log_equal_the_in_memory_ones(park_revs, tmp_path: Path) -> None:
    from k2pi.cli.process import write_outputs
    from k2pi.pipeline import ScanSlam
    from k2pi.step_log import read_step_log

    radar, revs = park_revs
    mem = ScanSlam(radar)
    mem.run(revs)
    out_b = tmp_path / "bounded"
    out_b.mkdir()
    bnd = ScanSlam(radar, step_log=out_b / "steps.jsonl", keep_results=2)
    bnd.run(revs)
    assert len(mem.results) == mem.n_results == bnd.n_results == N_FULL
    assert len(bnd.results) == 2 and not bnd.results_complete and mem.results_complete
    assert len(mem.frames) >= 3 and sum(any(m["accepted"] for m in r.matches) for r in mem.results) >= 10
    # The log reads back bit-identical results; the whole-run views agree exactly.
    back = list(read_step_log(bnd.step_log_path))
    assert len(back) == N_FULL
    for a, b in zip(mem.results, back):
        _results_equal(a, b)
    for a, b in zip(mem.all_results(), bnd.all_results()):
        _results_equal(a, b)
    for x, y in zip(mem.trajectory(), bnd.trajectory()):
        assert np.array_equal(x, y)
    # The frame-smoothed trajectory too (from the log's anchors and the final frames).
    assert sum(r.anchor is not None for r in mem.results) >= N_FULL - 1
    for x, y in zip(mem.smoothed_trajectory(), bnd.smoothed_trajectory()):
        assert np.array_equal(x, y)
    ga, gb = mem.global_map(), bnd.global_map()
    assert np.array_equal(ga["mean_db"], gb["mean_db"], equal_nan=True)
    assert ga["origin_xy_m"] == gb["origin_xy_m"] and np.array_equal(ga["counts"], gb["counts"])
    bnd.close()

    out_a = tmp_path / "memory"
    ra = write_outputs(mem, out_a, source="test")
    rb = write_outputs(bnd, out_b, source="test")
    files = sorted(p.name for p in out_a.iterdir())
    assert sorted(p.name for p in out_b.iterdir()) == sorted(files + ["steps.jsonl"])
    for name in ("trajectory.tum", "trajectory.kitti", "trajectory_times.txt", "dead_reckoning.tum",
                 "trajectory_smoothed.tum", "trajectory_smoothed.kitti",
                 "ground_truth.tum", "map.png", "map.pgm", "map.yaml", "fig5.png"):
        assert (out_a / name).read_bytes() == (out_b / name).read_bytes(), name
    timing = {"wall_time_s", "speed_x_real_time", "timings_s", "timings_ms_per_revolution", "files"}
    ja, jb = (json.loads((d / "report.json").read_text()) for d in (out_a, out_b))
    assert {k: v for k, v in ja.items() if k not in timing} == {k: v for k, v in jb.items() if k not in timing}
    assert ra["metrics"] == rb["metrics"] and ra["metrics"]["slam"]["ate"]["rmse_m"] > 0
    assert ja["revolutions"] == N_FULL


# -- a per-revolution store that grows ---------------------------------------------------

def _containers(obj) -> dict[str, object]:
    return {k: v for k, v in vars(obj).items()
            if isinstance(v, (list, dict, set, collections.deque, np.ndarray))}


def _size(v) -> int:
    return int(v.size) if isinstance(v, np.ndarray) else len(v)


def test_no_per_revolution_store_grows_in_bounded_mode(park_revs, tmp_path: Path) -> None:
    """Every container held by the pipeline, after N and after 3N revolutions: none may grow
    except the landmark frames (the area mapped) and stores with a fixed cap (checked)."""
    from k2pi.pipeline import DR_HISTORY_S, ScanSlam

    radar, revs = park_revs
    n = N_FULL // 3
    slam = ScanSlam(radar, step_log=tmp_path / "steps.jsonl", keep_results=3)
    m = slam.config.matching
    caps = {
        "frames": None,  # grows with the area mapped (one per frames.new_frame_distance_m of new ground)
        "events": 2000,  # the first 2000 events (then only counted)
        "counts": 64, "timings_s": 64,  # one key per kind / stage
        "_searchers": 2 * m.max_frames + 2, "_searcher_order": 2 * m.max_frames + 2,
        "_compass_hist_t": slam.config.ekf.compass_smoothing, "_compass_hist_h": slam.config.ekf.compass_smoothing,
        "_yaw_t": 64, "_yaw_y": 64,
    }
    slam.run(revs[:n])
    before = {k: _size(v) for k, v in _containers(slam).items()}
    slam.run(revs[n:])
    after = _containers(slam)
    assert set(after) == set(before)
    for name, v in after.items():
        size = _size(v)
        if isinstance(v, collections.deque) and v.maxlen is not None:
            assert size <= v.maxlen <= 1000, name
        elif name in caps:
            assert caps[name] is None or size <= caps[name], name
        else:
            assert size <= before[name], f"ScanSlam.{name} grew from {before[name]} to {size} over {2 * n} revolutions"
    assert len(slam.results) == 3 and slam.n_results == N_FULL
    assert len(slam.frames) > 1  # the frames did grow: the drive covered new ground
    # The Rust dead reckoner keeps DR_HISTORY_S behind the filter, whatever the run length.
    s0, s1 = slam.dr.span_s
    assert s1 - s0 <= DR_HISTORY_S + 2.0
    # The event log is capped.
    for i in range(3000):
        slam._event("test_event", i, 0.0, "x")
    assert len(slam.events) == 2000 and slam.counts["test_event"] == 3000


def _prediction_only(n: int, speed_mps: float = 3.0, yaw_rate: float = 0.05):
    """``n`` one-second revolutions without spectra (what a skipped live revolution is): a
    prediction-only step each, on a synthetic circular drive (odometer 50 Hz, compass 10 Hz)."""
    from k2pi.link.live import COMPASS_DTYPE, GPS_DTYPE, ODOMETER_DTYPE
    from k2pi.link.live_slam import SpectraRevolution

    bins = k2pi.RangeProcessor(k2pi.RadarConfig()).range_axis_m.size
    axis = np.zeros(0)
    for i in range(n):
        to = i + np.arange(1, 51) * 0.02
        odo = np.zeros(50, ODOMETER_DTYPE)
        odo["t_s"], odo["distance_m"] = to, speed_mps * 0.02
        tc = i + np.arange(10) * 0.1
        comp = np.zeros(10, COMPASS_DTYPE)
        comp["t_s"], comp["heading_rad"] = tc, np.mod(np.pi / 2 - yaw_rate * tc, 2 * np.pi)
        yield SpectraRevolution(
            index=i, t_s=np.array([i, i + 0.997]), encoder_angle_rad=axis,
            spectra=np.zeros((0, bins), np.float32), range_axis_m=axis, spectrum_t_s=axis,
            spectrum_azimuth_rad=axis, odometer=odo, compass=comp, gps=np.zeros(0, GPS_DTYPE))


def _traced_growth(slam, revs, n_warm: int, n_more: int) -> int:
    for i in range(2000):  # the event log full already (a bounded store: its first 2000 events)
        slam._event("warm_up", -1, 0.0, "fills the event log to its cap")
    it = iter(revs)
    for _ in range(n_warm):
        slam.step(next(it))
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        for _ in range(n_more):
            slam.step(next(it))
        return tracemalloc.get_traced_memory()[0] - base
    finally:
        tracemalloc.stop()


def test_python_memory_flat_over_many_revolutions_in_bounded_mode(tmp_path: Path) -> None:
    """tracemalloc over 400 more revolutions after 100: bounded mode keeps < 200 bytes per
    revolution (a result kept is ~900 B; what remains, ~120 B/revolution, is attributed by
    tracemalloc to allocations inside ``np.clip`` and ``np.unwrap`` and stops after ~2000
    revolutions whatever the pipeline keeps: a numpy / interpreter cache, not a store of the
    pipeline); the default mode keeps every result (> 500 B each), which shows the measure
    catches a store that grows."""
    from k2pi.pipeline import ScanSlam

    radar = k2pi.RadarConfig()
    bounded = ScanSlam(radar, step_log=tmp_path / "b.jsonl", keep_results=5)
    grow_b = _traced_growth(bounded, _prediction_only(500), 100, 400)
    unbounded = ScanSlam(radar)
    grow_u = _traced_growth(unbounded, _prediction_only(500), 100, 400)
    assert bounded.counts.get("revolution_skipped") == 500 and len(bounded.events) == 2000  # prediction only, as a skipped live revolution
    assert grow_b < 200 * 400, f"bounded mode kept {grow_b} bytes over 400 revolutions"
    assert grow_u > 500 * 400, grow_u
    # The log has them all, identical to the in-memory run.
    bounded.close()
    from k2pi.step_log import read_step_log

    for a, b in zip(unbounded.results, read_step_log(tmp_path / "b.jsonl"), strict=True):
        _results_equal(a, b)


def test_step_log_is_complete_when_the_process_is_killed(tmp_path: Path) -> None:
    """A child runs 37 revolutions with a step log, then SIGKILLs itself (no close, no
    flush at exit): every result it computed is on disk and equals an in-memory run."""
    from k2pi.pipeline import ScanSlam
    from k2pi.step_log import read_step_log

    log = tmp_path / "steps.jsonl"
    code = textwrap.dedent(f"""
        import os, signal, sys
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        import k2pi
        from k2pi.pipeline import ScanSlam
        from test_memory_bounds import _prediction_only
        slam = ScanSlam(k2pi.RadarConfig(), step_log={str(log)!r}, keep_results=1)
        for rev in _prediction_only(37):
            slam.step(rev)
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=120)
    assert p.returncode == -signal.SIGKILL, p.stderr.decode()
    mem = ScanSlam(k2pi.RadarConfig())
    mem.run(_prediction_only(37))
    back = list(read_step_log(log))
    assert len(back) == 37
    for a, b in zip(mem.results, back):
        _results_equal(a, b)
    # A last line cut short (a kill in the middle of a write) is ignored, the rest reads.
    text = log.read_text()
    log.write_text(text + text.splitlines()[-1][:50])
    assert len(list(read_step_log(log))) == 37
    log.write_text(text.replace("\n", "\nnot json\n", 1))
    with pytest.raises(InvalidInputError, match="line 2"):
        list(read_step_log(log))


def test_keep_results_needs_a_step_log_and_a_valid_size(tmp_path: Path) -> None:
    from k2pi.pipeline import ScanSlam

    with pytest.raises(InvalidInputError, match="step_log"):
        ScanSlam(k2pi.RadarConfig(), keep_results=10)
    for bad in (-1, 2.5, True):
        with pytest.raises(InvalidInputError, match="keep_results"):
            ScanSlam(k2pi.RadarConfig(), step_log=tmp_path / "x.jsonl", keep_results=bad)
    with pytest.raises(InvalidInputError, match="cannot write the step log"):
        ScanSlam(k2pi.RadarConfig(), step_log=tmp_path / "missing" / "x.jsonl")
    slam = ScanSlam(k2pi.RadarConfig(), step_log=tmp_path / "x.jsonl", keep_results=0)
    slam.run(_prediction_only(5))
    assert len(slam.results) == 0 and slam.n_results == 5 and slam.last_result().revolution == 4
    assert len(slam.trajectory()[0]) == 5 and len(slam.result_arrays()) == 5


def test_duration_stats_fixed_memory_and_percentiles_to_the_bin_width() -> None:
    from k2pi.link.live_slam import DurationStats

    rng = np.random.default_rng(5)
    x = rng.lognormal(math.log(0.05), 0.8, 20_000)
    st = DurationStats()
    size0 = st.counts.nbytes
    for v in x:
        st.add(v)
    assert st.counts.nbytes == size0 <= 40_000 and len(st) == x.size
    assert st.max_s == x.max() and math.isclose(st.total_s / st.n, x.mean(), rel_tol=1e-12)
    xs = np.sort(x)
    for q in (1, 50, 90, 99, 99.9):
        exact = xs[int(round(q / 100 * (x.size - 1)))]
        assert abs(st.percentile_s(q) / exact - 1) <= 0.0026, q
    s = st.summary_ms()
    assert s["max_ms"] == round(x.max() * 1e3, 2) and s["p50_ms"] == pytest.approx(np.median(x) * 1e3, rel=0.003)
    both = st.merged(DurationStats())
    assert both.n == st.n and np.array_equal(both.counts, st.counts)
    assert DurationStats().summary_ms()["p50_ms"] is None


def test_spooled_rows_equal_the_concatenation() -> None:
    """``k2pi process`` keeps the GPS track for Fig. 5 on disk as it comes: what it reads back
    is exactly the concatenation of the per-revolution arrays."""
    from k2pi.cli.process import _SpoolRows
    from k2pi.recording import GPS_DTYPE

    rng = np.random.default_rng(2)
    parts = []
    for n in (1, 0, 3, 1, 2):
        a = np.zeros(n, GPS_DTYPE)
        a["t_s"], a["x_m"], a["y_m"] = rng.normal(size=(3, n))
        parts.append(a)
    sp = _SpoolRows()
    for a in parts:
        sp.append(a)
    back = sp.read()
    assert back.dtype == GPS_DTYPE and np.array_equal(back, np.concatenate(parts))
    assert _SpoolRows().read() is None
