"""``k2pi record``: every message received from the radar and the sensors lands in the
recording; a recorder killed with SIGKILL loses at most the last second and the file reads."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time

import numpy as np

from k2pi.link.onboard import Onboard, RadarRow, SensorLine, colossus_configuration
from k2pi.link.recorder import LinkRecorder
from k2pi.link.sensors_server import SensorServer, SimSensorEncoder
from k2pi.link.server import ColossusServer, PowerQuantiser, serve_rows
from k2pi.recording import Recording

AZ, BINS = 36, 30
CFG = colossus_configuration(3.0 + 0.5 * np.arange(BINS), AZ, 1.0)


def events(n_rev, t0):
    rng = np.random.default_rng(5)
    odo = np.zeros(10 * n_rev, dtype=[("t_s", "f8"), ("distance_m", "f8")])
    odo["t_s"] = np.arange(odo.size) * 0.1 + 0.01
    odo["distance_m"] = 0.2
    comp = np.zeros(10 * n_rev, dtype=[("t_s", "f8"), ("heading_rad", "f8")])
    comp["t_s"] = np.arange(comp.size) * 0.1 + 0.02
    comp["heading_rad"] = 0.3
    lines = SimSensorEncoder(t0).lines(odometer_rows=odo, compass_rows=comp)
    power = rng.uniform(0, 100, (n_rev, AZ, BINS)).astype(np.float32)
    ev = [RadarRow(r + a / AZ, a * 2 * np.pi / AZ, power[r, a]) for r in range(n_rev)
          for a in range(AZ)]
    ev += [SensorLine(t, l) for t, l in lines]
    ev.sort(key=lambda e: e.t_s)
    return ev, power


def wait_for(cond, timeout=5.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.01)
    return False


def test_recorder_keeps_every_message(tmp_path):
    path = tmp_path / "live.mcap"
    with ColossusServer(CFG, port=0, keepalive_interval_s=0.2) as radar, \
            SensorServer(tcp_port=0) as sensors:
        rec = LinkRecorder(path, *radar.address, sensor_host=sensors.address[0],
                           sensor_port=sensors.address[1], idle_timeout_s=3.0)
        th = threading.Thread(target=rec.run, kwargs={"max_connects": 1}, daemon=True)
        th.start()
        assert wait_for(lambda: radar.n_clients == 1 and sensors.n_clients == 1)
        time.sleep(0.2)
        t0 = rec.t0_unix_s + 0.5
        ev, power = events(3, t0)
        Onboard(radar, sensors, t0_unix_s=t0, rate=10.0).run(ev)
        assert wait_for(lambda: rec.stats.spectra == 3 * AZ and rec.stats.odometer == 30
                        and rec.stats.compass == 30)
        rec.stop()
        th.join(5)
    r = Recording(path)
    revs = list(r.revolutions())
    assert [len(v.spectrum_t_s) for v in revs] == [AZ] * 3
    q = PowerQuantiser(8)
    for k, v in enumerate(revs):
        np.testing.assert_allclose(v.spectra, q.to_db(q.to_counts(power[k])), atol=1e-6)
        np.testing.assert_allclose(v.spectrum_t_s, 0.5 + k + np.arange(AZ) / AZ, atol=1e-6)
        np.testing.assert_allclose(v.range_axis_m, 3.0 + 0.5 * np.arange(BINS), atol=1e-5)
    odo = r.odometer()
    assert odo.size == 30 and np.allclose(odo["distance_m"], 0.2)
    np.testing.assert_allclose(odo["t_s"], 0.5 + np.arange(30) * 0.1 + 0.01, atol=1e-6)
    comp = r.compass()
    assert comp.size == 30 and np.allclose(comp["heading_rad"], 0.3, atol=1e-4)
    assert rec.stats.write_errors == 0


def test_recorder_killed_with_sigkill_loses_at_most_the_last_second(tmp_path):
    path = tmp_path / "killed.mcap"
    with ColossusServer(CFG, port=0, keepalive_interval_s=0.2) as radar:
        host, port = radar.address
        # The subprocess imports the installed k2pi (the source tree has no built extension).
        proc = subprocess.Popen([sys.executable, "-m", "k2pi.cli", "record", str(path),
                                 "--radar", f"{host}:{port}"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            assert wait_for(lambda: radar.n_clients == 1, 20.0)
            time.sleep(0.3)  # start_fft_data
            rows = [(i / AZ, (i % AZ) * 2 * np.pi / AZ, np.full(BINS, 7.0, np.float32))
                    for i in range(AZ * 3)]
            serve_rows(radar, rows, t0_unix_s=time.time(), rate=1.0)  # 3 s of radar at 36 az/s
            wait_for(lambda: radar.stats.frames_sent == 3 * AZ, 1.0)
            sent = radar.stats.frames_sent
            proc.send_signal(signal.SIGKILL)
            proc.wait(5)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(5)
    assert sent == 3 * AZ
    r = Recording(path)
    n = sum(1 for _ in r.messages(["/radar/range_spectrum"]))
    summary = r.summary()
    assert not summary.complete  # no footer: it was killed
    assert n >= sent - AZ * 1.0  # at most the last second (AZ azimuths) lost
    assert n <= sent
