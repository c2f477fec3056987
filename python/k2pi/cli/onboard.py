"""``k2pi onboard``: be the radar. Simulate (live), compute spectra, serve them over Colossus.

Beat frames come from ``k2pi.Simulator`` azimuth by azimuth; each spectrum is computed with
``k2pi.RangeProcessor`` as it arrives, quantised (8- or 16-bit, scaling in docs/link.md) and
served to up to 3 Colossus clients; the vehicle sensors (NMEA heading/GNSS, odometer line
protocol) are served over TCP and/or UDP on the same clock.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time

from k2pi.errors import InvalidInputError


def _hostport(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit():
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    return host or "127.0.0.1", int(port)


def add_parser(sub: argparse._SubParsersAction, name: str) -> argparse.ArgumentParser:
    p = sub.add_parser(name, help="serve simulated radar spectra (Colossus) and vehicle sensors")
    p.add_argument("--scenario", default="park", help="simulator scenario name or TOML path")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--config", help="radar configuration TOML ([radar] table)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on")
    p.add_argument("--port", type=int, default=6317, help="Colossus TCP port (0: any)")
    p.add_argument("--sensor-port", type=int, default=6318,
                   help="sensor lines TCP port (0: any, -1: off)")
    p.add_argument("--sensor-udp", type=_hostport, action="append", default=[],
                   metavar="HOST:PORT", help="also send each sensor line as a UDP datagram")
    p.add_argument("--rate", type=float, default=1.0,
                   help="speed factor over real time (0: as fast as possible)")
    p.add_argument("--bit-depth", type=int, choices=(8, 16), default=8)
    p.add_argument("--floor-db", type=float, default=-40.0, help="power of count 0, dB")
    p.add_argument("--db-per-count", type=float, default=None,
                   help="dB per count (default 0.5 for 8-bit, 1/256 for 16-bit)")
    p.add_argument("--encoder-size", type=int, default=5760)
    p.add_argument("--max-revolutions", type=int, default=None)
    p.add_argument("--wait-client", type=float, default=0.0, metavar="S",
                   help="wait up to S seconds for a first client before starting the drive")
    return p


def run(args: argparse.Namespace) -> int:
    import k2pi
    from k2pi.config import load_radar_config
    from k2pi.link.onboard import Onboard, colossus_configuration, simulator_events
    from k2pi.link.sensors_server import SensorServer, SimSensorEncoder
    from k2pi.link.server import ColossusServer, PowerQuantiser

    missing = [n for n in ("Simulator", "RangeProcessor") if not hasattr(k2pi, n)]
    if missing:
        raise InvalidInputError(f"this build of k2pi has no {' or '.join(missing)}")
    config = load_radar_config(args.config) if args.config else None
    sim = k2pi.Simulator(args.scenario, seed=args.seed, config=config)
    cfg = sim.config
    processor = k2pi.RangeProcessor(cfg)
    colossus = colossus_configuration(processor.range_axis_m, cfg.azimuths_per_revolution,
                                      cfg.rotation_rate_hz, encoder_size=args.encoder_size)
    quantiser = PowerQuantiser(args.bit_depth, args.floor_db, args.db_per_count)
    radar = ColossusServer(colossus, host=args.host, port=args.port, bit_depth=args.bit_depth)
    sensors = None
    if args.sensor_port >= 0 or args.sensor_udp:
        sensors = SensorServer(host=args.host,
                               tcp_port=args.sensor_port if args.sensor_port >= 0 else None,
                               udp_targets=args.sensor_udp)
    t0 = time.time()
    radar.start()
    try:
        if sensors is not None:
            sensors.start()
        print(f"k2pi onboard: scenario {sim.scenario_name!r}, {sim.duration_s:.1f} s; Colossus on "
              f"{radar.address[0]}:{radar.address[1]}"
              + (f", sensors on TCP {sensors.address[1]}" if sensors and sensors.tcp_port
                 is not None else ""), file=sys.stderr, flush=True)
        deadline = time.monotonic() + args.wait_client
        while radar.n_clients == 0 and time.monotonic() < deadline:
            time.sleep(0.02)
        onboard = Onboard(radar, sensors, quantiser=quantiser, t0_unix_s=t0,
                          rate=args.rate if args.rate > 0 else None)
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, lambda *_: onboard.stop())
        events = simulator_events(sim, processor, sensors=SimSensorEncoder(t0),
                                  max_revolutions=args.max_revolutions)
        try:
            stats = onboard.run(events)
        except KeyboardInterrupt:
            stats = onboard.stats
        time.sleep(0.2)  # let the last frames leave the queues
    finally:
        radar.stop()
        if sensors is not None:
            sensors.stop()
    lat = sorted(onboard.latencies_s)
    p50 = lat[len(lat) // 2] * 1e3 if lat else float("nan")
    p99 = lat[int(len(lat) * 0.99)] * 1e3 if lat else float("nan")
    print(f"k2pi onboard: {stats.radar_rows} azimuths, {stats.sensor_lines} sensor lines, "
          f"beat-in→queued latency p50 {p50:.2f} ms p99 {p99:.2f} ms, late {stats.late_events}; "
          f"server {radar.stats.as_dict()}", file=sys.stderr)
    return 0
