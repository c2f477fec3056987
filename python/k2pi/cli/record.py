"""``k2pi record OUT``: record a live Colossus radar (+ vehicle sensors) into a k2pi recording."""

from __future__ import annotations

import argparse
import sys
import threading

from k2pi.cli._interrupt import stop_on_signals


def add_parser(sub: argparse._SubParsersAction, name: str) -> argparse.ArgumentParser:
    p = sub.add_parser(name, help="record a live radar and vehicle sensors to an MCAP file")
    p.add_argument("out", help="recording to write (.mcap)")
    p.add_argument("--radar", default="127.0.0.1:6317", metavar="HOST:PORT")
    p.add_argument("--sensors", default=None, metavar="HOST:PORT",
                   help="sensor line stream (TCP; with --sensors-udp, a local UDP port)")
    p.add_argument("--sensors-udp", action="store_true")
    p.add_argument("--config", help="radar configuration TOML written on /radar/config")
    p.add_argument("--db-per-count", type=float, default=None,
                   help="dB per count (default 0.5 for 8-bit data, 1/256 for 16-bit)")
    p.add_argument("--floor-db", type=float, default=-40.0)
    p.add_argument("--duration", type=float, default=None, metavar="S")
    p.add_argument("--once", action="store_true",
                   help="stop when the radar closes the connection (the end of a replay)")
    p.add_argument("--stats-json", default=None, metavar="PATH",
                   help="write the message counts to PATH at the end")
    p.add_argument("--stop-with-parent", type=int, default=None, metavar="PID",
                   help=argparse.SUPPRESS)  # k2pi live's child: stop when PID is gone
    p.add_argument("--ready-line", action="store_true",
                   help=argparse.SUPPRESS)  # print "k2pi record: connected" on stdout
    return p


def run(args: argparse.Namespace) -> int:
    from k2pi.cli.onboard import _hostport
    from k2pi.config import load_radar_config
    from k2pi.link.recorder import LinkRecorder

    rh, rp = _hostport(args.radar)
    sh = sp = None
    if args.sensors:
        sh, sp = _hostport(args.sensors)
    rec = LinkRecorder(args.out, rh, rp, sensor_host=sh, sensor_port=sp,
                       sensor_udp=args.sensors_udp,
                       radar_config=load_radar_config(args.config) if args.config else None,
                       db_per_count=args.db_per_count, floor_db=args.floor_db)
    if args.stop_with_parent is not None:
        threading.Thread(target=_stop_with_parent, args=(args.stop_with_parent, rec),
                         daemon=True).start()
    print(f"k2pi record: {args.radar} -> {args.out}", file=sys.stderr, flush=True)
    on_connected = None
    if args.ready_line:
        def on_connected() -> None:
            print("k2pi record: connected", flush=True)
    # Ctrl-C / SIGTERM stop the recorder (the socket loop ends, the writer closes): never an
    # exception inside a write or inside the close (cli/_interrupt.py).
    with stop_on_signals(lambda _reason: rec.stop(), command="k2pi record"):
        rec.run(duration_s=args.duration, once=args.once, on_connected=on_connected)
    stats = {**rec.stats.as_dict(), "link": rec.client.stats.as_dict()}
    if args.stats_json:
        import json
        import os

        tmp = args.stats_json + ".tmp"
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump(stats, fh)
        os.replace(tmp, args.stats_json)
    print(f"k2pi record: {rec.stats.as_dict()}; link {rec.client.stats.as_dict()}",
          file=sys.stderr)
    return 0


def _stop_with_parent(pid: int, rec) -> None:
    """Stop recording when the process that started this one is gone (re-parented)."""
    import os

    while not rec.stopped.wait(0.5):
        if os.getppid() != pid:
            rec.stop()
            return
