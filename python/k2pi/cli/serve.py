"""``k2pi serve RUN``: replay a recording as live Colossus radar + vehicle sensor streams."""

from __future__ import annotations

import argparse
import sys
import time

from k2pi.cli.onboard import _hostport


def add_parser(sub: argparse._SubParsersAction, name: str) -> argparse.ArgumentParser:
    p = sub.add_parser(name, help="replay a recording as live radar (Colossus) + sensor streams")
    p.add_argument("run", help="the recording (.mcap)")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=6317, help="Colossus TCP port (0: any)")
    p.add_argument("--sensor-port", type=int, default=6318,
                   help="sensor lines TCP port (0: any, -1: off)")
    p.add_argument("--sensor-udp", type=_hostport, action="append", default=[],
                   metavar="HOST:PORT")
    p.add_argument("--rate", type=float, default=1.0,
                   help="speed factor over real time, e.g. 10 (0: as fast as possible)")
    p.add_argument("--bit-depth", type=int, choices=(8, 16), default=8)
    p.add_argument("--floor-db", type=float, default=-40.0, help="power of count 0, dB")
    p.add_argument("--db-per-count", type=float, default=None)
    p.add_argument("--encoder-size", type=int, default=5760)
    p.add_argument("--wait-client", type=float, default=0.0, metavar="S",
                   help="wait up to S seconds for the first client(s) before starting")
    p.add_argument("--loop", type=int, default=1, metavar="N",
                   help="replay the recording N times in a row (0: forever), each pass shifted "
                        "in time by the recording's span: for a closed-loop drive "
                        "(e.g. the simulated park lap), a drive N times as long")
    p.add_argument("--clients", type=int, default=1, metavar="N",
                   help="with --wait-client: wait for N radar clients, e.g. 2 for "
                        "k2pi live --record (the recorder and the pipeline)")
    return p


def run(args: argparse.Namespace) -> int:
    import k2pi
    from k2pi.link.onboard import Onboard
    from k2pi.errors import InvalidInputError
    from k2pi.link.replay import looped_revolutions, open_replay, recording_events
    from k2pi.link.sensors_server import SensorServer, SimSensorEncoder
    from k2pi.link.server import ColossusServer, PowerQuantiser
    from k2pi.recording import Recording

    factory = getattr(k2pi, "RangeProcessor", None)
    if args.loop < 0:
        raise InvalidInputError(f"--loop must be ≥ 0 (0: forever), got {args.loop}")
    with Recording(args.run) as rec:
        origin_ns = rec.time_origin_unix_ns
        colossus, revs, spectra, proc = open_replay(rec, processor_factory=factory,
                                                    encoder_size=args.encoder_size)
        if args.loop != 1:
            revs = looped_revolutions(revs, rec, args.loop or None)
        t0 = origin_ns * 1e-9 if origin_ns else time.time()
        radar = ColossusServer(colossus, host=args.host, port=args.port,
                               bit_depth=args.bit_depth)
        sensors = None
        if args.sensor_port >= 0 or args.sensor_udp:
            sensors = SensorServer(host=args.host,
                                   tcp_port=args.sensor_port if args.sensor_port >= 0 else None,
                                   udp_targets=args.sensor_udp)
        radar.start()
        try:
            if sensors is not None:
                sensors.start()
            print(f"k2pi serve: {args.run} ({'spectra' if spectra else 'beat frames'}) at "
                  f"{args.rate}x" + (f", {args.loop or 'endless'} passes" if args.loop != 1
                                     else "") + "; Colossus on {radar.address[0]}:{radar.address[1]}"
                  + (f", sensors on TCP {sensors.address[1]}" if sensors is not None
                     and sensors.tcp_port is not None else ""), file=sys.stderr, flush=True)
            deadline = time.monotonic() + args.wait_client
            want = max(1, args.clients)
            while radar.n_clients < want and time.monotonic() < deadline:
                time.sleep(0.02)
            if args.wait_client > 0:
                time.sleep(0.2)  # the clients' start_fft_data
            onboard = Onboard(radar, sensors, t0_unix_s=t0,
                              quantiser=PowerQuantiser(args.bit_depth, args.floor_db,
                                                       args.db_per_count),
                              rate=args.rate if args.rate > 0 else None)
            try:
                stats = onboard.run(recording_events(revs, spectra=spectra, processor=proc,
                                                     sensors=SimSensorEncoder(t0)))
            except KeyboardInterrupt:
                stats = onboard.stats
            time.sleep(0.2)
        finally:
            radar.stop()
            if sensors is not None:
                sensors.stop()
    print(f"k2pi serve: {stats.radar_rows} azimuths, {stats.sensor_lines} sensor lines, "
          f"late {stats.late_events}; server {radar.stats.as_dict()}", file=sys.stderr)
    return 0
