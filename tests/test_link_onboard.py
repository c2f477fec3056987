"""The onboard server: paced radar rows and sensor lines on one clock, over loopback, and the
Colossus configuration derived from a range axis. The end-to-end run on the simulator and the
Rust range processor is exercised when both are built in."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

import k2pi
from k2pi.errors import InvalidInputError
from k2pi.link import nmea, odometer
from k2pi.link.client import ColossusClient
from k2pi.link.onboard import Onboard, RadarRow, SensorLine, colossus_configuration
from k2pi.link.sensors_server import SensorReceiver, SensorServer, SimSensorEncoder
from k2pi.link.server import ColossusServer

T0 = 1_800_000_000.0


def test_colossus_configuration_reproduces_the_range_axis():
    axis = 3.0 + np.arange(97) * 0.999308  # a spacing that is not whole 0.1 mm
    cfg = colossus_configuration(axis, 360, 1.0)
    assert (cfg.azimuth_samples, cfg.range_in_bins, cfg.rotation_speed_mhz, cfg.packet_rate) == (
        360, 97, 1000, 360)
    # float32 range_gain on the wire: within 1e-7 relative
    from k2pi.link.colossus import encode, parse_all
    back = parse_all(encode(cfg))[0][0]
    np.testing.assert_allclose(back.range_axis_m(), axis, rtol=2e-7, atol=1e-6)
    with pytest.raises(InvalidInputError, match="uniform"):
        colossus_configuration(np.array([3.0, 4.0, 6.0]), 360, 1.0)


def test_onboard_paces_radar_and_sensors_on_one_clock():
    az, bins = 36, 20
    axis = 3.0 + np.arange(bins) * 0.5
    cfg = colossus_configuration(axis, az, 1.0)
    odo = np.zeros(20, dtype=[("t_s", "f8"), ("distance_m", "f8")])
    odo["t_s"] = np.arange(20) * 0.1
    odo["distance_m"] = 0.1
    comp = np.zeros(20, dtype=[("t_s", "f8"), ("heading_rad", "f8")])
    comp["t_s"] = np.arange(20) * 0.1 + 0.05
    comp["heading_rad"] = 1.0
    lines = SimSensorEncoder(T0).lines(odometer_rows=odo, compass_rows=comp)
    events = [RadarRow(r + a / az, a * 2 * np.pi / az, np.full(bins, 10.0 + a, np.float32))
              for r in range(2) for a in range(az)]
    events += [SensorLine(t, l) for t, l in lines]
    events.sort(key=lambda e: e.t_s)
    with ColossusServer(cfg, port=0, keepalive_interval_s=0.1) as radar, \
            SensorServer(tcp_port=0) as sensors:
        client = ColossusClient(*radar.address, idle_timeout_s=2.0)
        rx = SensorReceiver(*sensors.address)
        revs, sens = [], []
        th1 = threading.Thread(target=lambda: revs.extend(
            client.revolutions(max_revolutions=2, max_connects=1)), daemon=True)
        th2 = threading.Thread(target=lambda: sens.extend(rx.sentences(timeout_s=1.5)),
                               daemon=True)
        th1.start()
        th2.start()
        deadline = time.monotonic() + 3
        while (radar.n_clients < 1 or sensors.n_clients < 1) and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.1)
        onboard = Onboard(radar, sensors, t0_unix_s=T0, rate=10.0)
        t = time.monotonic()
        stats = onboard.run(events)
        elapsed = time.monotonic() - t
        th1.join(3)
        th2.join(3)
    assert stats.radar_rows == 72 and stats.sensor_lines == 40
    assert elapsed == pytest.approx((events[-1].t_s - events[0].t_s) / 10.0, abs=0.15)
    assert len(revs) == 2
    np.testing.assert_allclose(revs[1].t_unix_s, T0 + 1 + np.arange(az) / az, atol=1e-6)
    # default scaling: 0.5 dB per count from -40 dB
    np.testing.assert_array_equal(revs[0].bins[:, 0], (2 * (50 + np.arange(az))).astype(np.uint8))
    assert len(sens) == 40
    odos = [s for s in sens if isinstance(s, odometer.Odometer)]
    hdgs = [s for s in sens if isinstance(s, nmea.Hdg)]
    np.testing.assert_allclose([o.t_unix_s for o in odos], T0 + odo["t_s"], atol=1e-6)
    np.testing.assert_allclose([h.t_unix_s for h in hdgs], T0 + comp["t_s"], atol=1e-3)
    assert odos[-1].total_m == pytest.approx(2.0)


@pytest.mark.skipif(not (hasattr(k2pi, "Simulator") and hasattr(k2pi, "RangeProcessor")),
                    reason="needs k2pi.Simulator and k2pi.RangeProcessor")
def test_onboard_end_to_end_on_the_simulator():
    from k2pi.link.onboard import simulator_events

    sim = k2pi.Simulator("park", seed=0)
    proc = k2pi.RangeProcessor(sim.config)
    cfg = colossus_configuration(proc.range_axis_m, sim.config.azimuths_per_revolution,
                                 sim.config.rotation_rate_hz)
    with ColossusServer(cfg, port=0) as radar:
        client = ColossusClient(*radar.address, idle_timeout_s=5.0)
        revs = []
        th = threading.Thread(target=lambda: revs.extend(
            client.revolutions(max_revolutions=2, max_connects=1)), daemon=True)
        th.start()
        deadline = time.monotonic() + 3
        while radar.n_clients < 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.1)
        onboard = Onboard(radar, None, t0_unix_s=T0, rate=None)
        sim2 = k2pi.Simulator("park", seed=0)
        onboard.run(simulator_events(sim2, proc, max_revolutions=2))
        th.join(10)
    assert len(revs) == 2
    # What came over the wire is the quantised spectrum of the same beats.
    ref = k2pi.Simulator("park", seed=0).next_revolution()
    power = proc.process(ref.beats)
    counts = onboard.quantiser.to_counts(power)
    diff = np.abs(revs[0].bins.astype(int) - counts.astype(int))
    assert np.max(diff) <= 1  # per-azimuth vs batched float rounding at a count boundary
    np.testing.assert_allclose(revs[0].t_unix_s, T0 + ref.t_s, atol=1e-6)
