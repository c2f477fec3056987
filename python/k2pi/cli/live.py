"""``k2pi live --radar HOST:PORT --sensors HOST:PORT --out DIR``: Scan-SLAM on live streams.

Each radar revolution goes through the SLAM pipeline as soon as it completes
(:class:`k2pi.link.live_slam.LiveSlam`): ``DIR/trajectory.tum`` gets one pose per revolution,
appended and flushed; the map (``map.png``, ``map.pgm`` + ``map.yaml``) is rewritten every
``--map-interval`` seconds; one line per revolution on stderr gives its latency (last azimuth
received → pose written) and processing time. At the end: the outputs of ``k2pi process``
(trajectory files, map, Fig. 5, ``report.json`` with a ``live`` section) and a summary —
revolutions received / processed / skipped and why, latency p50 / p99 / max.

Memory stays bounded over any run length: the pipeline keeps its last few per-revolution
results in memory and streams every one to ``DIR/steps.jsonl`` (``k2pi.step_log``), from
which the final outputs are written; what grows is only the area mapped (landmark frames).

``--record RUN.mcap`` also records every message (``k2pi record`` in a child process with its
own connections, started before the pipeline's link: it gets everything even when the
pipeline falls behind or dies). ``--once`` stops when the radar closes the
connection (the end of a ``k2pi serve`` replay) instead of reconnecting.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from k2pi.cli._interrupt import stop_on_signals


def add_parser(sub: argparse._SubParsersAction, name: str) -> argparse.ArgumentParser:
    p = sub.add_parser(name, help="Scan-SLAM on a live radar + vehicle sensor stream",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--radar", default="127.0.0.1:6317", metavar="HOST:PORT",
                   help="Colossus radar (or k2pi onboard / serve)")
    p.add_argument("--sensors", default=None, metavar="HOST:PORT",
                   help="sensor line stream (TCP; with --sensors-udp, a local UDP port)")
    p.add_argument("--sensors-udp", action="store_true")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    p.add_argument("--record", default=None, metavar="RUN.mcap",
                   help="also record every message received to this file")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S seconds (default: until Ctrl-C / SIGTERM)")
    p.add_argument("--once", action="store_true",
                   help="stop when the radar closes the connection (end of a replay)")
    p.add_argument("--config", default=None, metavar="PIPELINE.toml",
                   help="pipeline tables ([range], [imaging], [matching], [frames], [ekf], [output])")
    p.add_argument("--radar-config", default=None, metavar="RADAR.toml",
                   help="radar configuration (default: the k2pi profile)")
    p.add_argument("--max-backlog", type=int, default=4, metavar="N",
                   help="completed revolutions allowed to wait; beyond, the oldest is skipped")
    p.add_argument("--map-interval", type=float, default=5.0, metavar="S",
                   help="rewrite the map every S seconds of wall clock")
    p.add_argument("--db-per-count", type=float, default=None,
                   help="link power scaling, dB per count (default 0.5 for 8-bit, 1/256 for 16-bit)")
    p.add_argument("--floor-db", type=float, default=-40.0, help="power of count 0, dB")
    p.add_argument("--quiet", action="store_true", help="no per-revolution lines")
    return p


def _line(log) -> str:
    extra = ""
    if log.skipped:
        extra += "  [skipped: behind, prediction only]"
    if log.discarded_before:
        extra += f"  [{log.discarded_before} skipped revolutions discarded before: data gap]"
    if log.pipeline_skipped:
        extra += f"  [prediction only: {log.pipeline_skipped}]"
    return (f"rev {log.index:5d}  t {log.t_s:9.2f} s  x {log.pose[0]:8.2f}  y {log.pose[1]:8.2f}  "
            f"yaw {log.pose[2]:+.3f}  latency {1e3 * log.latency_s:7.1f} ms  "
            f"process {1e3 * log.process_s:7.1f} ms  glue {1e3 * log.glue_s:5.2f} ms  "
            f"backlog {log.backlog}{extra}")


def print_live_summary(rep: dict, file=None) -> None:
    file = file if file is not None else sys.stderr
    lat, proc = rep["latency"], rep["processing"]
    print(f"k2pi live: {rep['revolutions_received']} revolutions received, "
          f"{rep['revolutions_processed']} processed, {rep['revolutions_skipped']} skipped"
          f" ({rep['stop_reason']}; {rep['wall_time_s']:.1f} s)", file=file)
    if rep["revolutions_skipped"]:
        idx = rep["skipped_indices"]
        print(f"  skipped: {rep['skipped_reason']}; revolutions {idx[:50]}"
              + (" ..." if len(idx) > 50 else ""), file=file)
        if rep.get("skipped_discarded"):
            print(f"  {rep['skipped_discarded']} skipped revolutions discarded (a gap in the "
                  "radar data: the pipeline was stalled)", file=file)
    if rep["pipeline_prediction_only"]:
        print("  prediction only: " + ", ".join(
            f"{k} ({v})" for k, v in rep["pipeline_prediction_only"].items()), file=file)
    if lat["p50_ms"] is not None:
        print(f"  latency p50 {lat['p50_ms']:.1f} ms  p99 {lat['p99_ms']:.1f} ms  "
              f"max {lat['max_ms']:.1f} ms;  processing p50 {proc['p50_ms']:.1f} ms  "
              f"p99 {proc['p99_ms']:.1f} ms  max {proc['max_ms']:.1f} ms", file=file)
    glue = rep.get("glue") or {}
    if glue.get("p50_ms") is not None:
        print(f"  glue (live code outside the SLAM step) p50 {glue['p50_ms']:.2f} ms  "
              f"max {glue['max_ms']:.2f} ms;  maps written {rep['maps_written']} "
              f"({rep['map_time_s']:.2f} s in the background)", file=file)
    cpu = rep.get("cpu_s") or {}
    if cpu:
        print("  cpu s: " + ", ".join(f"{k} {v:.2f}" for k, v in cpu.items()), file=file)
    print(f"  link: {rep['partial_revolutions']} partial revolutions dropped, "
          f"{rep['lost_packets']} lost packets, {rep['sensor_messages']} sensor messages "
          f"({rep['sensor_dropped']} dropped)", file=file)
    if "recording" in rep:
        r = rep["recording"]
        if "spectra" in r:
            print(f"  recorded to {r['path']} (process {r.get('process')}): {r['spectra']} "
                  f"spectra, {r['odometer']} odometer, {r['compass']} compass, {r['gps']} gps, "
                  f"{r['write_errors']} write errors", file=file)
        else:
            print(f"  recording {r['path']}: {r.get('error')}", file=file)
    if rep.get("error"):
        print(f"  error: {rep['error']}", file=file)


def run(args: argparse.Namespace) -> int:
    from k2pi import RadarConfig
    from k2pi.cli.onboard import _hostport
    from k2pi.cli.process import KEEP_RESULTS, STEP_LOG, load_pipeline_config
    from k2pi.config import load_radar_config
    from k2pi.errors import InvalidInputError
    from k2pi.link.live import LiveLink
    from k2pi.link.live_slam import LiveSlam
    from k2pi.link.server import PowerQuantiser
    from k2pi.pipeline import ScanSlam

    if args.max_backlog < 1:
        raise InvalidInputError(f"--max-backlog must be ≥ 1, got {args.max_backlog}")
    if args.map_interval <= 0:
        raise InvalidInputError(f"--map-interval must be > 0, got {args.map_interval}")
    rh, rp = _hostport(args.radar)
    sh = sp = None
    if args.sensors:
        sh, sp = _hostport(args.sensors)
    radar = load_radar_config(args.radar_config) if args.radar_config else RadarConfig()
    cfg = load_pipeline_config(args.config)
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InvalidInputError(f"cannot create the output folder {out}: {exc}") from exc
    # Bounded memory: the last few results in memory, every one streamed to DIR/steps.jsonl.
    slam = ScanSlam(radar, cfg, step_log=out / STEP_LOG, keep_results=KEEP_RESULTS)
    quantiser = None
    if args.db_per_count is not None:
        # to_db does not depend on the bit depth once db_per_count is given.
        quantiser = PowerQuantiser(8, args.floor_db, args.db_per_count)
    elif args.floor_db != -40.0:
        quantiser = _DepthScaling(args.floor_db, PowerQuantiser)
    link = LiveLink(rh, rp, sensor_host=sh, sensor_port=sp, sensor_udp=args.sensors_udp,
                    quantiser=quantiser, max_backlog=args.max_backlog)
    recorder = None
    if args.record:
        from k2pi.link.recorder import RecorderProcess

        recorder = RecorderProcess(args.record, args.radar, sensors=args.sensors,
                                   sensor_udp=args.sensors_udp,
                                   radar_config_path=args.radar_config,
                                   db_per_count=args.db_per_count, floor_db=args.floor_db,
                                   once=args.once)
    live = LiveSlam(link, slam, args.out, recorder=recorder, map_interval_s=args.map_interval,
                    on_revolution=None if args.quiet else
                    (lambda log: print(_line(log), file=sys.stderr, flush=True)))
    print(f"k2pi live: radar {args.radar}" + (f", sensors {args.sensors}" if args.sensors else "")
          + f" -> {args.out}" + (f", recording {args.record}" if args.record else ""),
          file=sys.stderr, flush=True)
    # Ctrl-C / SIGTERM end the link (cli/_interrupt.py): the outputs are closed after the
    # revolution in hand, never interrupted inside a write.
    try:
        with stop_on_signals(live.stop, command="k2pi live"):
            rep = live.run(duration_s=args.duration, stop_when_radar_closes=args.once)
    finally:
        slam.close()
    print_live_summary(rep)
    return 0 if rep.get("error") is None else 1


class _DepthScaling:
    """Default dB per count of the data's bit depth, from a given floor."""

    def __init__(self, floor_db: float, quantiser_cls) -> None:
        self._q = {8: quantiser_cls(8, floor_db), 16: quantiser_cls(16, floor_db)}

    def to_db(self, counts):
        import numpy as np

        return self._q[8 if np.asarray(counts).dtype == np.uint8 else 16].to_db(counts)
