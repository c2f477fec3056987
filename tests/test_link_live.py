"""LiveLink: radar revolutions bundled with the sensors of their span, over loopback; a slow
consumer gets the oldest waiting revolutions as skipped bundles (no spectra, every sensor
message of their span, counted and listed); a stalled one past the stub bound loses radar
revolutions but no odometer distance. The held backlog never exceeds its bound."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from k2pi.link.live import LiveLink
from k2pi.link.onboard import Onboard, RadarRow, SensorLine, colossus_configuration
from k2pi.link.sensors_server import SensorServer, SimSensorEncoder
from k2pi.link.server import ColossusServer

AZ, BINS = 36, 16
T0 = 1_800_000_000.0


def drive(n_rev, odo_hz=20):
    odo = np.zeros(n_rev * odo_hz, dtype=[("t_s", "f8"), ("distance_m", "f8")])
    odo["t_s"] = np.arange(odo.size) / odo_hz + 0.001
    odo["distance_m"] = 0.05 + 0.001 * np.arange(odo.size)
    comp = np.zeros(n_rev * 10, dtype=[("t_s", "f8"), ("heading_rad", "f8")])
    comp["t_s"] = np.arange(comp.size) / 10 + 0.002
    comp["heading_rad"] = np.linspace(0, 1, comp.size)
    gps = np.zeros(n_rev, dtype=[("t_s", "f8"), ("x_m", "f8"), ("y_m", "f8")])
    gps["t_s"] = np.arange(n_rev) + 0.5
    gps["x_m"] = np.arange(n_rev) * 4.0
    gps["y_m"] = -2.0
    lines = SimSensorEncoder(T0).lines(odometer_rows=odo, compass_rows=comp, gps_rows=gps)
    ev = [RadarRow(r + a / AZ, a * 2 * np.pi / AZ, np.full(BINS, float(r), np.float32))
          for r in range(n_rev) for a in range(AZ)]
    ev += [SensorLine(t, l) for t, l in lines]
    ev.sort(key=lambda e: e.t_s)
    return ev, odo, comp, gps


def serve_and_consume(n_rev, rate, consume, **live_kw):
    cfg = colossus_configuration(3.0 + np.arange(BINS), AZ, 1.0)
    ev, odo, comp, gps = drive(n_rev)
    with ColossusServer(cfg, port=0, keepalive_interval_s=0.2) as radar, \
            SensorServer(tcp_port=0) as sensors:
        live = LiveLink(*radar.address, sensor_host=sensors.address[0],
                        sensor_port=sensors.address[1], t0_unix_s=T0, idle_timeout_s=1.0,
                        **live_kw)
        out = []
        th = threading.Thread(target=lambda: consume(live, out), daemon=True)
        th.start()
        deadline = time.monotonic() + 3
        while (radar.n_clients < 1 or sensors.n_clients < 1) and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.15)
        Onboard(radar, sensors, t0_unix_s=T0, rate=rate).run(ev)
        time.sleep(0.3)
        live.stop()
        th.join(5)
    return live, out, odo, comp, gps


def test_bundles_carry_the_sensors_of_their_span():
    def consume(live, out):
        out.extend(live.revolutions(max_revolutions=4))

    live, out, odo, comp, gps = serve_and_consume(5, 10.0, consume)
    assert [b.index for b in out] == [0, 1, 2, 3]
    for k, b in enumerate(out):
        np.testing.assert_allclose(b.t_s, k + np.arange(AZ) / AZ, atol=1e-6)
        assert b.t_end_s == pytest.approx(k + 1.0, abs=1e-6)
        np.testing.assert_allclose(b.power_db, float(k), atol=0.25)
        in_span = (odo["t_s"] < k + 1) & (odo["t_s"] >= (k if k else -np.inf))
        np.testing.assert_allclose(b.odometer["distance_m"], odo["distance_m"][in_span],
                                   atol=1e-5)
        assert b.compass.size == 10 and b.gps.size == 1
        assert b.gps["x_m"][0] == pytest.approx(4.0 * k, abs=1e-3)
        assert b.gps["y_m"][0] == pytest.approx(-2.0, abs=1e-3)
    assert live.stats.skipped == 0


def span_rows(rows, b, first):
    """The rows of ``rows`` inside bundle ``b``'s span (the first bundle takes earlier ones)."""
    t0 = -np.inf if first else b.t_s[0] - 1e-9
    return rows[(rows["t_s"] < b.t_end_s) & (rows["t_s"] >= t0)]


def test_a_slow_consumer_skips_the_oldest_and_keeps_every_sensor_message():
    def consume(live, out):
        for b in live.revolutions():
            out.append(b)
            if not b.skipped:
                time.sleep(0.25)  # "processing" takes 2.5 revolutions at 10x

    live, out, odo, comp, gps = serve_and_consume(12, 10.0, consume, max_backlog=1)
    st = live.stats
    assert st.received == 12 and st.skipped > 0 and st.discarded == 0
    # Every revolution is handed out, in order: skipped ones without their spectra.
    assert [b.index for b in out] == list(range(12))
    assert st.handed_out == 12 and live.pending == 0 and live.pending_skipped == 0
    skipped = [b for b in out if b.skipped]
    assert [b.index for b in skipped] == list(st.skipped_indices) and len(skipped) == st.skipped
    assert st.max_waiting <= 1  # never more than max_backlog revolutions of spectra held
    for b in out:
        k = b.index
        assert b.n_azimuths == AZ and b.t_end_s == pytest.approx(k + 1.0, abs=1e-6)
        if b.skipped:
            assert b.power_db is None and b.encoder_angle_rad.size == 0
            np.testing.assert_allclose(b.t_s, [k, k + (AZ - 1) / AZ], atol=1e-6)
        else:
            np.testing.assert_allclose(b.power_db, float(k), atol=0.25)
        # Each bundle, skipped or not, carries exactly the sensor messages of its own span.
        first = k == 0
        np.testing.assert_allclose(b.odometer["distance_m"],
                                   span_rows(odo, b, first)["distance_m"], atol=1e-5)
        assert b.compass.size == span_rows(comp, b, first).size == 10
        assert b.gps.size == 1
    assert len(st.latencies_s) == len(out)


def test_a_stalled_consumer_discards_stubs_beyond_the_bound_and_keeps_the_distance():
    def consume(live, out):
        for b in live.revolutions():
            out.append(b)
            if b.index == 0:
                time.sleep(1.3)  # stalled for 13 revolutions at 10x

    live, out, odo, comp, gps = serve_and_consume(16, 10.0, consume, max_backlog=2,
                                                  max_skipped_waiting=3)
    st = live.stats
    assert st.received == 16 and st.discarded > 0
    assert st.handed_out + st.discarded == 16
    assert sum(b.discarded_before for b in out) == st.discarded
    idx = [b.index for b in out]
    assert idx == sorted(idx) and idx[0] == 0 and idx[-1] == 15
    # A discarded revolution's sensor messages went to the next bundle: no distance lost.
    carried = sum(float(b.odometer["distance_m"].sum()) for b in out)
    assert carried == pytest.approx(
        float(odo["distance_m"][odo["t_s"] < out[-1].t_end_s].sum()), abs=1e-4)
