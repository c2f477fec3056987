"""NMEA 0183 sentences and the odometer line protocol: published examples, round trips,
checksums, stream parsing of damaged input, and the sensor server over loopback TCP and UDP."""

from __future__ import annotations

import functools
import math
import socket
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from k2pi.errors import InvalidInputError
from k2pi.link import nmea, odometer
from k2pi.link.sensors_server import SensorReceiver, SensorServer, SimSensorEncoder

# Widely published NMEA examples (their checksums are part of the examples).
GGA = "$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47"
RMC = "$GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W*6A"
VTG = "$GPVTG,054.7,T,034.4,M,005.5,N,010.2,K*48"


def xor_checksum(body: str) -> str:
    return f"{functools.reduce(lambda a, b: a ^ b, body.encode(), 0):02X}"


def test_published_examples_parse():
    g = nmea.parse(GGA)
    assert g.time_of_day_s == 12 * 3600 + 35 * 60 + 19
    assert g.lat_deg == pytest.approx(48 + 7.038 / 60) and g.lon_deg == pytest.approx(11 + 31 / 60)
    assert (g.quality, g.satellites, g.hdop, g.altitude_m) == (1, 8, 0.9, 545.4)
    r = nmea.parse(RMC)
    assert r.valid and r.date == (1994, 3, 23)
    assert r.speed_mps == pytest.approx(22.4 * 1852 / 3600) and r.course_deg == 84.4
    v = nmea.parse(VTG)
    assert v.course_deg == 54.7 and v.speed_mps == pytest.approx(10.2 / 3.6)


def test_encoded_sentences_have_the_xor_checksum():
    line = nmea.encode(nmea.Hdt(274.07)).decode()
    assert line == "$HEHDT,274.07,T*" + xor_checksum("HEHDT,274.07,T") + "\r\n"


@pytest.mark.parametrize("line", [GGA, RMC, VTG])
def test_one_flipped_character_fails_the_checksum(line):
    bad = line.replace("4807", "4806") if "4807" in line else line.replace("054.7", "054.8")
    with pytest.raises(InvalidInputError, match="checksum"):
        nmea.parse(bad)


lat = st.floats(-89.9, 89.9)
lon = st.floats(-179.9, 179.9)
tod = st.integers(0, 8_639_999).map(lambda c: c / 100.0)
speed = st.floats(0, 60)
angle = st.floats(0, 359.99)
tstamp = st.one_of(st.none(), st.integers(1_600_000_000_000, 1_900_000_000_000).map(
    lambda ms: ms / 1000.0))


@given(st.one_of(
    st.builds(nmea.Hdt, angle.map(lambda a: round(a, 2)), t_unix_s=tstamp),
    st.builds(nmea.Hdg, angle.map(lambda a: round(a, 2)), t_unix_s=tstamp),
    st.builds(nmea.Gga, tod, lat, lon, t_unix_s=tstamp),
    st.builds(nmea.Rmc, tod, st.booleans(), lat, lon, speed, angle.map(lambda a: round(a, 2)),
              st.tuples(st.integers(2000, 2079), st.integers(1, 12), st.integers(1, 28)),
              t_unix_s=tstamp),
    st.builds(nmea.Vtg, angle.map(lambda a: round(a, 2)), speed, t_unix_s=tstamp),
))
@settings(max_examples=300)
def test_nmea_round_trip(s):
    back = nmea.parse(nmea.encode(s))
    assert type(back) is type(s)
    for name in ("heading_deg", "course_deg", "time_of_day_s"):
        if hasattr(s, name):
            assert getattr(back, name) == pytest.approx(getattr(s, name), abs=0.006)
    if hasattr(s, "lat_deg"):  # 6 decimals of minutes: < 2e-8 degrees (2 mm)
        assert back.lat_deg == pytest.approx(s.lat_deg, abs=2e-8)
        assert back.lon_deg == pytest.approx(s.lon_deg, abs=2e-8)
    if hasattr(s, "speed_mps"):
        assert back.speed_mps == pytest.approx(s.speed_mps, abs=1e-3)
    if s.t_unix_s is None:
        assert back.t_unix_s is None
    else:
        assert back.t_unix_s == pytest.approx(s.t_unix_s, abs=1e-6)


def test_stream_parser_counts_and_skips_bad_lines():
    p = nmea.NmeaStreamParser(extra={odometer.ADDRESS: odometer.parse})
    good_odo = odometer.encode(odometer.Odometer(3, 1.7e9, 0.25, 10.0))
    stream = (GGA.encode() + b"\r\n" + b"garbage line\r\n" + RMC.replace("*6A", "*00").encode()
              + b"\r\n" + b"$GPZDA,1,2*" + xor_checksum("GPZDA,1,2").encode() + b"\r\n"
              + b"x" * 1000 + b"\r\n" + VTG.encode() + b"\r\n" + good_odo)
    for i in range(0, len(stream), 7):
        p.feed(stream[i:i + 7])
    msgs = p.messages()
    assert [type(m).__name__ for m in msgs] == ["Gga", "Vtg", "Odometer"]
    assert p.stats.bad_checksum == 1 and p.stats.unknown == 1
    assert p.stats.malformed == 1 and p.stats.overlong == 1


def test_local_tangent_plane_round_trip_and_scale():
    plane = nmea.LocalTangentPlane(45.0, 3.0)
    la, lo = plane.to_latlon(1000.0, 2000.0)
    assert plane.to_xy(la, lo) == pytest.approx((1000.0, 2000.0), abs=1e-6)
    # 1 minute of latitude is ~1852 m (1843 m at 45° on WGS-84: 1/60 degree of meridian arc)
    assert plane.to_xy(45.0 + 1 / 60, 3.0)[1] == pytest.approx(1852.3, abs=10)


def test_heading_to_yaw():
    assert nmea.heading_to_yaw_rad(0.0) == pytest.approx(math.pi / 2)  # north
    assert nmea.heading_to_yaw_rad(math.pi / 2) == pytest.approx(0.0)  # east
    assert nmea.heading_to_yaw_rad(math.pi) == pytest.approx(-math.pi / 2)  # south


# ----------------------------------------------------------------------------- odometer


def test_odometer_golden_line():
    o = odometer.Odometer(7, 1700000000.5, 0.0125, 12.5)
    body = "PK2OD,7,1700000000.500000,0.01250,12.50000"
    assert odometer.encode(o) == f"${body}*{xor_checksum(body)}\r\n".encode()
    assert odometer.parse(odometer.encode(o)) == o


@pytest.mark.parametrize("line,match", [
    ("$PK2OD,1,2,3*00", "checksum"),
    ("PK2OD,1,2,3,4", "start"),
    ("$PK2OD,1,2,3*" + xor_checksum("PK2OD,1,2,3"), "5 fields"),
    ("$PK2OD,a,2,3,4*" + xor_checksum("PK2OD,a,2,3,4"), "number"),
    ("$PK2OD,1,nan,3,4*" + xor_checksum("PK2OD,1,nan,3,4"), "range"),
])
def test_odometer_bad_lines(line, match):
    with pytest.raises(InvalidInputError, match=match):
        odometer.parse(line)


def test_odometer_tracker_recovers_lost_distance():
    tr = odometer.OdometerTracker()
    total = 0.0
    got = 0.0
    for seq in range(20):
        d = 0.01 * (seq + 1)
        total += d
        if seq in (5, 6, 13):
            continue  # lost on the way
        got += tr.push(odometer.Odometer(seq, float(seq), d, total))
    assert tr.stats.lost == 3
    assert got == pytest.approx(total)


# ----------------------------------------------------------------------------- sockets


def sim_rows():
    odo = np.zeros(10, dtype=[("t_s", "f8"), ("distance_m", "f8")])
    odo["t_s"] = np.arange(10) * 0.1
    odo["distance_m"] = 0.4
    comp = np.zeros(5, dtype=[("t_s", "f8"), ("heading_rad", "f8")])
    comp["t_s"] = np.arange(5) * 0.2 + 0.05
    comp["heading_rad"] = 0.5
    gps = np.zeros(2, dtype=[("t_s", "f8"), ("x_m", "f8"), ("y_m", "f8")])
    gps["t_s"] = [0.0, 1.0]
    gps["x_m"] = [0.0, 3.0]
    gps["y_m"] = [0.0, 4.0]
    return odo, comp, gps


def test_sim_sensor_encoder_orders_and_timestamps_lines():
    odo, comp, gps = sim_rows()
    enc = SimSensorEncoder(1_700_000_000.0)
    lines = enc.lines(odometer_rows=odo, compass_rows=comp, gps_rows=gps)
    ts = [t for t, _ in lines]
    assert ts == sorted(ts) and len(lines) == 10 + 5 + 2 * 3
    parsed = [nmea.parse(l) if b"PK2OD" not in l else odometer.parse(l) for _, l in lines]
    for (t, _), m in zip(lines, parsed):
        assert m.t_unix_s == pytest.approx(1_700_000_000.0 + t, abs=1e-3)
    vtg = [m for m in parsed if isinstance(m, nmea.Vtg)]
    assert vtg[1].speed_mps == pytest.approx(5.0, abs=1e-3)
    assert vtg[1].course_deg == pytest.approx(math.degrees(math.atan2(3, 4)), abs=0.01)
    hdg = [m for m in parsed if isinstance(m, nmea.Hdg)]
    assert hdg[0].heading_rad == pytest.approx(0.5, abs=1e-4)


def test_sensor_server_tcp_and_udp_over_loopback():
    odo, comp, gps = sim_rows()
    lines = SimSensorEncoder(1_700_000_000.0).lines(odometer_rows=odo, compass_rows=comp,
                                                     gps_rows=gps)
    udp_rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp_rx.bind(("127.0.0.1", 0))
    udp_rx.settimeout(2.0)
    with SensorServer(tcp_port=0, udp_targets=[udp_rx.getsockname()]) as srv:
        rx = SensorReceiver(*srv.address)
        deadline = time.monotonic() + 3
        while srv.n_clients < 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        for _, line in lines:
            srv.publish(line)
        got = []
        for s in rx.sentences(timeout_s=2.0):
            got.append(s)
            if len(got) == len(lines):
                break
        datagrams = [udp_rx.recv(1024) for _ in lines]
    udp_rx.close()
    assert len(got) == len(lines)
    assert datagrams == [l for _, l in lines]


@pytest.mark.skipif(not hasattr(__import__("k2pi"), "Simulator"), reason="needs k2pi.Simulator")
def test_simulator_sensors_survive_the_wire():
    import k2pi

    rev = k2pi.Simulator("park", seed=0).next_revolution()
    t0 = 1_700_000_000.0
    plane = nmea.LocalTangentPlane()
    lines = SimSensorEncoder(t0, plane).lines(odometer_rows=rev.odometer,
                                              compass_rows=rev.compass, gps_rows=rev.gps)
    p = nmea.NmeaStreamParser(extra={odometer.ADDRESS: odometer.parse})
    p.feed(b"".join(l for _, l in lines))
    msgs = p.messages()
    assert p.stats.sentences == len(lines)
    odos = [m for m in msgs if isinstance(m, odometer.Odometer)]
    np.testing.assert_allclose([o.delta_m for o in odos], rev.odometer["distance_m"], atol=1e-5)
    np.testing.assert_allclose([o.t_unix_s - t0 for o in odos], rev.odometer["t_s"], atol=1e-6)
    hdg = [m for m in msgs if isinstance(m, nmea.Hdg)]
    err = np.angle(np.exp(1j * (np.radians([h.heading_deg for h in hdg])
                                - rev.compass["heading_rad"])))
    assert np.max(np.abs(err)) < np.radians(0.006)  # 2 decimals of a degree on the wire
    ggas = [m for m in msgs if isinstance(m, nmea.Gga)]
    xy = np.array([plane.to_xy(g.lat_deg, g.lon_deg) for g in ggas])
    np.testing.assert_allclose(xy, np.column_stack([rev.gps["x_m"], rev.gps["y_m"]]), atol=0.005)
