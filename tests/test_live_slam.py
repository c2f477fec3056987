"""``k2pi live`` over real loopback sockets: a simulated park drive replayed by the ``k2pi serve``
machinery at 10x real time, consumed by ``k2pi live``. Every revolution arrives and gets a
pose (checked against the simulator's true track); with a one-revolution backlog and an
expensive pipeline configuration the pipeline falls behind, says which revolutions it skipped
(they still get a prediction-only pose from their odometer and compass), and the recording
made at the same time still holds every message."""

from __future__ import annotations

import collections
import json
import threading
import time

import numpy as np
import pytest

import k2pi

pytestmark = pytest.mark.skipif(
    not all(hasattr(k2pi, n) for n in ("Simulator", "RangeProcessor", "TrajectoryEkf")),
    reason="needs the simulator, the range processor and the EKF built in")

N_REV = 8
RATE = 10.0


@pytest.fixture(scope="module")
def park_run(tmp_path_factory):
    """An 8-revolution simulated park drive (beat frames) and its per-revolution truth."""
    from k2pi.recording import RecordingWriter

    path = tmp_path_factory.mktemp("live") / "park.mcap"
    sim = k2pi.Simulator("park", seed=3)
    truth, counts = [], collections.Counter()
    with RecordingWriter(path, sim.config, metadata={"scenario": "park"}) as w:
        for _ in range(N_REV):
            rev = sim.next_revolution()
            truth.append((rev.true_pose[0].copy(), rev.true_pose[-1].copy(), rev.true_pose[len(rev.true_pose) // 2].copy()))
            counts["odometer"] += len(rev.odometer)
            counts["compass"] += len(rev.compass)
            counts["gps"] += len(rev.gps)
            w.write_revolution(rev)
    return path, truth, counts


class Replay:
    """``k2pi serve RUN --rate 10`` in a thread, on ephemeral loopback ports; it starts the
    replay once ``clients`` radar clients and ``sensor_clients`` sensor clients are connected,
    and closes the streams when the recording is over (as ``k2pi serve`` does)."""

    def __init__(self, path, clients=1, sensor_clients=1):
        from k2pi.link.replay import open_replay
        from k2pi.link.sensors_server import SensorServer
        from k2pi.link.server import ColossusServer
        from k2pi.recording import Recording

        self.rec = Recording(path)
        colossus, self.revs, self.spectra, self.proc = open_replay(
            self.rec, processor_factory=k2pi.RangeProcessor)
        self.radar = ColossusServer(colossus, port=0, keepalive_interval_s=0.2)
        self.sensors = SensorServer(tcp_port=0)
        self.radar.start()
        self.sensors.start()
        self.clients, self.sensor_clients = clients, sensor_clients
        self.stats = None
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    @property
    def radar_addr(self):
        return f"127.0.0.1:{self.radar.address[1]}"

    @property
    def sensor_addr(self):
        return f"127.0.0.1:{self.sensors.address[1]}"

    def _run(self):
        from k2pi.link.onboard import Onboard
        from k2pi.link.replay import recording_events
        from k2pi.link.sensors_server import SimSensorEncoder

        try:
            deadline = time.monotonic() + 20
            while (self.radar.n_clients < self.clients
                   or self.sensors.n_clients < self.sensor_clients) and time.monotonic() < deadline:
                time.sleep(0.02)
            time.sleep(0.2)  # the clients' start_fft_data
            t0 = time.time()
            onboard = Onboard(self.radar, self.sensors, t0_unix_s=t0, rate=RATE)
            self.stats = onboard.run(recording_events(
                self.revs, spectra=self.spectra, processor=self.proc,
                sensors=SimSensorEncoder(t0)))
            time.sleep(0.3)
        finally:
            self.radar.stop()
            self.sensors.stop()
            self.rec.close()


def run_live(argv, replay, timeout_s=120):
    """``k2pi live ... --once`` in this thread (bounded by a watchdog that stops the replay)."""
    from k2pi.cli import main

    watchdog = threading.Timer(timeout_s, lambda: (replay.radar.stop(), replay.sensors.stop()))
    watchdog.daemon = True
    watchdog.start()
    try:
        rc = main(["live", "--radar", replay.radar_addr, "--sensors", replay.sensor_addr,
                   "--once", "--quiet", *argv])
    finally:
        watchdog.cancel()
    replay.thread.join(30)
    assert not replay.thread.is_alive()
    return rc


def read_tum(path):
    rows = [list(map(float, l.split())) for l in path.read_text().splitlines()
            if l.strip() and not l.startswith("#")]
    return np.array(rows).reshape(-1, 8)


def test_every_revolution_is_received_and_tracked_at_10x(park_run, tmp_path, capsys):
    path, truth, counts = park_run
    replay = Replay(path)
    out = tmp_path / "out"
    # A backlog larger than the run: nothing is skipped whatever the machine's speed.
    assert run_live(["--out", str(out), "--max-backlog", "64", "--map-interval", "0.3"],
                    replay) == 0
    report = json.loads((out / "report.json").read_text())
    live = report["live"]
    assert live["revolutions_received"] == N_REV
    assert live["revolutions_processed"] == N_REV
    # Every GPS fix sent over the sensor link (NMEA) reached Fig. 5's track.
    assert counts["gps"] > 0 and report["gps_fixes"] == counts["gps"]
    assert live["revolutions_skipped"] == 0 and live["skipped_indices"] == []
    assert live["lost_packets"] == 0 and live["partial_revolutions"] == 0
    assert live["stop_reason"] == "radar closed the connection"
    assert replay.stats.radar_rows == N_REV * 360
    lat = live["latency"]
    assert 0 < lat["p50_ms"] <= lat["p99_ms"] <= lat["max_ms"]
    assert live["processing"]["max_ms"] <= lat["max_ms"]
    assert live["maps_written"] >= 1 and (out / "map.png").is_file() and (out / "map.yaml").is_file()
    assert live["map_errors"] == 0 and live["map_writer"] == "forked child"
    err = capsys.readouterr().err
    assert f"{N_REV} revolutions received, {N_REV} processed, 0 skipped" in err
    assert "latency p50" in err

    traj = read_tum(out / "trajectory.tum")
    assert len(traj) == N_REV and np.all(np.diff(traj[:, 0]) == pytest.approx(1.0, abs=0.01))
    # Bounded memory: the pipeline kept only its last results in memory, every one of them
    # went to steps.jsonl, from which the final trajectory was written.
    from k2pi.cli.process import KEEP_RESULTS
    from k2pi.step_log import read_step_log

    assert live["pipeline_results_in_memory"] == min(N_REV, KEEP_RESULTS)
    assert live["step_log"] == str(out / "steps.jsonl")
    steps = list(read_step_log(out / "steps.jsonl"))
    assert len(steps) == N_REV
    np.testing.assert_allclose(traj[:, 1:3], [s.pose[:2] for s in steps], atol=1e-6)
    # Against the simulator's truth: the live run starts at the origin (no surveyed start),
    # so compare the distance from the start and the heading change at each revolution's
    # middle (the filter's time, the trajectory's timestamps).
    start = truth[0][0]
    true_d = np.array([np.hypot(*(t[2][:2] - start[:2])) for t in truth])
    est_d = np.hypot(traj[:, 1], traj[:, 2])
    assert true_d[-1] > 10.0  # the drive went somewhere
    np.testing.assert_allclose(est_d, true_d, atol=1.0)
    est_yaw = 2 * np.arctan2(traj[:, 6], traj[:, 7])
    true_dyaw = np.array([t[2][2] - start[2] for t in truth])
    d = np.angle(np.exp(1j * ((est_yaw - est_yaw[0]) - (true_dyaw - true_dyaw[0]))))
    assert np.max(np.abs(d)) < np.radians(3.0)


def count_topics(mcap_path):
    from mcap.reader import make_reader

    c = collections.Counter()
    with open(mcap_path, "rb") as fh:
        for _schema, channel, _msg in make_reader(fh).iter_messages():
            c[channel.topic] += 1
    return c


def test_a_slow_pipeline_skips_revolutions_and_the_recording_keeps_everything(
        park_run, tmp_path, capsys):
    path, truth, counts = park_run
    # A real but expensive configuration: 1024² images at 0.2 m, a ±6° rotation search in
    # 0.25° steps against up to 4 frames — far more than 0.1 s per revolution on any machine.
    cfg = tmp_path / "slow.toml"
    cfg.write_text("[imaging]\nwidth_px = 1024\ncell_m = 0.2\n"
                   "[matching]\nrotation_range_deg = 6.0\nrotation_step_deg = 0.25\n"
                   "max_frames = 4\n[frames]\nnew_frame_distance_m = 0.5\n")
    replay = Replay(path, clients=2, sensor_clients=2)  # live + its recorder
    out, rec = tmp_path / "out", tmp_path / "rec.mcap"
    assert run_live(["--out", str(out), "--record", str(rec), "--max-backlog", "1",
                     "--config", str(cfg)], replay) == 0
    report = json.loads((out / "report.json").read_text())
    live = report["live"]
    assert live["revolutions_received"] == N_REV
    assert live["revolutions_skipped"] > 0
    assert live["revolutions_processed"] + live["revolutions_skipped"] == N_REV
    assert live["revolutions_predicted"] == live["revolutions_skipped"]
    assert live["skipped_discarded"] == 0
    assert "processing fell behind" in live["skipped_reason"]
    assert live["max_waiting"] <= 1
    # Every revolution has a pose: the skipped ones from a prediction-only step.
    traj = read_tum(out / "trajectory.tum")
    assert len(traj) == N_REV
    np.testing.assert_allclose(np.diff(traj[:, 0]), 1.0, atol=0.01)
    skipped = sorted(live["skipped_indices"])
    assert len(skipped) == live["revolutions_skipped"]
    # The per-revolution log says which ones, and the pipeline only predicted those.
    rows = [l.split(",") for l in (out / "live_revolutions.csv").read_text().splitlines()[1:]]
    assert [int(r[0]) for r in rows] == list(range(N_REV))
    assert [int(r[0]) for r in rows if r[9] == "1"] == skipped
    assert report["counts"].get("revolution_skipped", 0) == len(skipped)
    assert "recording_gap" not in report["counts"]  # no sensor data was lost with them
    # Dead reckoning across the skipped ones keeps the track (distance from the start).
    start = truth[0][0]
    true_d = np.array([np.hypot(*(t[2][:2] - start[:2])) for t in truth])
    np.testing.assert_allclose(np.hypot(traj[:, 1], traj[:, 2]), true_d, atol=1.5)
    err = capsys.readouterr().err
    assert f"{live['revolutions_skipped']} skipped" in err and "processing fell behind" in err

    # The recording got every message the replay sent.
    got = count_topics(rec)
    assert got["/radar/range_spectrum"] == N_REV * 360
    assert got["/vehicle/odometer"] == counts["odometer"]
    assert got["/vehicle/compass"] == counts["compass"]
    assert got["/vehicle/gps"] == counts["gps"]
    assert live["recording"]["write_errors"] == 0


def test_spectra_on_another_range_axis_are_resampled_onto_the_pipelines():
    from k2pi.link.live_slam import to_range_axis

    out_axis = 3.0 + np.arange(98) * 1.0
    ramp = lambda r: (0.5 * r - 7.0).astype(np.float32)  # noqa: E731 - linear in range: exact
    same = out_axis.astype(np.float32).astype(np.float64)  # the float32 axis of the link
    p = np.vstack([ramp(same), ramp(same) + 1.0])
    np.testing.assert_array_equal(to_range_axis(p, same, out_axis), p)
    # A finer, shifted axis (a Navtech-like bin spacing) covering only part of the range.
    in_axis = 10.0 + np.arange(300) * 0.175
    q = to_range_axis(np.vstack([ramp(in_axis)] * 2), in_axis, out_axis)
    inside = (out_axis >= in_axis[0]) & (out_axis <= in_axis[-1])
    np.testing.assert_allclose(q[:, inside], np.vstack([ramp(out_axis[inside])] * 2), atol=1e-4)
    assert np.all(np.isnan(q[:, ~inside]))
    with pytest.raises(ValueError, match="range axis"):
        to_range_axis(np.zeros((2, 5), np.float32), in_axis, out_axis)


def test_the_background_map_is_the_pipelines_own_map():
    """The map thread works from a snapshot taken between two revolutions; the snapshot gives
    exactly what ScanSlam.global_map gives on the pipeline itself, and does not change when
    the pipeline goes on."""
    from k2pi.link.live_slam import _MapSnapshot
    from k2pi.pipeline import ScanSlam

    sim = k2pi.Simulator("park", seed=3)
    slam = ScanSlam(sim.config)
    for _ in range(4):
        slam.step(sim.next_revolution())
    assert len(slam.frames) >= 1
    snap = _MapSnapshot(slam)
    want = slam.global_map()
    got = snap.global_map()
    np.testing.assert_array_equal(got["counts"], want["counts"])
    np.testing.assert_array_equal(np.isnan(got["mean_db"]), np.isnan(want["mean_db"]))
    np.testing.assert_allclose(got["mean_db"], want["mean_db"], equal_nan=True)
    assert got["origin_xy_m"] == want["origin_xy_m"] and got["cell_m"] == want["cell_m"]
    for _ in range(3):
        slam.step(sim.next_revolution())
    again = snap.global_map()
    np.testing.assert_array_equal(again["counts"], want["counts"])
