"""``k2pi serve``: a recording of range spectra and sensors replayed as live streams over
loopback; what the client receives is the recording, quantised, on the recording's clock."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

import k2pi
from k2pi.cli import main
from k2pi.link import odometer
from k2pi.link.client import ColossusClient
from k2pi.link.onboard import Onboard
from k2pi.link.replay import open_replay, recording_events
from k2pi.link.sensors_server import SensorReceiver, SensorServer, SimSensorEncoder
from k2pi.link.server import ColossusServer, PowerQuantiser
from k2pi.recording import Recording, RecordingWriter

AZ, BINS = 36, 40
ORIGIN_NS = 1_750_000_000_000_000_000
T0_SIM = 1_700_000_000.0


def write_spectra_run(path, n_rev=3):
    cfg = k2pi.RadarConfig(azimuths_per_revolution=AZ)
    rng = np.random.default_rng(3)
    spectra = rng.uniform(0, 120, (n_rev, AZ, BINS)).astype(np.float32)
    with RecordingWriter(path, cfg, source="radar", time_origin_unix_ns=ORIGIN_NS) as w:
        for r in range(n_rev):
            for a in range(AZ):
                t = r + a / AZ
                w.write_range_spectrum(t, a * 2 * np.pi / AZ, spectra[r, a], r, a, 3.0, 0.5)
                if a % 4 == 0:
                    w.write_odometer(t + 0.001, 0.05)
    return spectra


def test_replay_of_a_spectra_recording_over_loopback(tmp_path):
    path = tmp_path / "run.mcap"
    spectra = write_spectra_run(path)
    with Recording(path) as rec:
        colossus, revs, is_spectra, proc = open_replay(rec)
        assert is_spectra and proc is None
        assert colossus.range_in_bins == BINS and colossus.range_offset_m == 3.0
        t0 = rec.time_origin_unix_ns * 1e-9
        with ColossusServer(colossus, port=0) as radar, SensorServer(tcp_port=0) as sensors:
            client = ColossusClient(*radar.address, idle_timeout_s=3.0)
            rx = SensorReceiver(*sensors.address)
            got, sens = [], []
            th = threading.Thread(target=lambda: got.extend(
                client.revolutions(max_revolutions=3, max_connects=1)), daemon=True)
            th2 = threading.Thread(target=lambda: sens.extend(rx.sentences(timeout_s=1.0)),
                                   daemon=True)
            th.start()
            th2.start()
            deadline = time.monotonic() + 3
            while (radar.n_clients < 1 or sensors.n_clients < 1) and time.monotonic() < deadline:
                time.sleep(0.01)
            time.sleep(0.1)
            onboard = Onboard(radar, sensors, t0_unix_s=t0, rate=20.0)
            onboard.run(recording_events(revs, spectra=True, sensors=SimSensorEncoder(t0)))
            th.join(5)
            th2.join(5)
    assert len(got) == 3
    q = PowerQuantiser(8)
    for r, rev in enumerate(got):
        np.testing.assert_array_equal(rev.bins, q.to_counts(spectra[r]))
        np.testing.assert_allclose(rev.t_unix_s, ORIGIN_NS * 1e-9 + r + np.arange(AZ) / AZ,
                                   atol=1e-6)
    odos = [s for s in sens if isinstance(s, odometer.Odometer)]
    assert len(odos) == 3 * AZ // 4
    assert odos[0].t_unix_s == pytest.approx(ORIGIN_NS * 1e-9 + 0.001, abs=1e-6)


def test_k2pi_serve_runs_a_recording_to_the_end(tmp_path, capsys):
    path = tmp_path / "run.mcap"
    write_spectra_run(path, n_rev=2)
    assert main(["serve", str(path), "--port", "0", "--sensor-port", "-1", "--rate", "0"]) == 0
    err = capsys.readouterr().err
    assert f"{2 * AZ} azimuths" in err and "spectra" in err


@pytest.mark.skipif(not (hasattr(k2pi, "Simulator") and hasattr(k2pi, "RangeProcessor")),
                    reason="needs k2pi.Simulator and k2pi.RangeProcessor")
def test_replay_of_a_simulated_beat_recording_computes_the_spectra(tmp_path):
    path = tmp_path / "sim.mcap"
    sim = k2pi.Simulator("park", seed=1)
    with RecordingWriter(path, sim.config, metadata={"scenario": "park"}) as w:
        for _ in range(2):
            w.write_revolution(sim.next_revolution())
    with Recording(path) as rec:
        colossus, revs, is_spectra, proc = open_replay(rec, processor_factory=k2pi.RangeProcessor)
        assert not is_spectra and colossus.range_in_bins == len(proc.range_axis_m)
        with ColossusServer(colossus, port=0) as radar:
            client = ColossusClient(*radar.address, idle_timeout_s=5.0)
            got = []
            th = threading.Thread(target=lambda: got.extend(
                client.revolutions(max_revolutions=2, max_connects=1)), daemon=True)
            th.start()
            deadline = time.monotonic() + 3
            while radar.n_clients < 1 and time.monotonic() < deadline:
                time.sleep(0.01)
            time.sleep(0.1)
            onboard = Onboard(radar, None, t0_unix_s=T0_SIM, rate=None)
            onboard.run(recording_events(revs, spectra=False, processor=proc))
            th.join(10)
    ref = k2pi.Simulator("park", seed=1).next_revolution()
    counts = onboard.quantiser.to_counts(proc.process(ref.beats))
    assert len(got) == 2
    assert np.max(np.abs(got[0].bins.astype(int) - counts.astype(int))) <= 1
