"""``k2pi simulate``: simulate a K2Pi drive and stream it to an MCAP recording.

The recording (docs/recording.md) holds the radar configuration, one beat frame per azimuth,
the odometer, compass, GPS and ground-truth messages, the true pose of every azimuth, and the
scene's scatterers as an attachment. ``--truth`` also writes the true trajectory (at the
odometer rate) as a TUM file. Nothing of the run is kept in memory: each revolution is
written as soon as it is simulated.
"""

from __future__ import annotations

import argparse
import io
import math
import sys
import time
from pathlib import Path

from k2pi.cli._interrupt import stop_on_signals
from k2pi.errors import InvalidInputError


def add_parser(sub: argparse._SubParsersAction, name: str) -> argparse.ArgumentParser:
    p = sub.add_parser(name, help="simulate a drive and write it as an MCAP recording",
                       description=__doc__)
    p.add_argument("scenario", help="a built-in scenario (park, street, field) or a scenario TOML")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="seconds of drive to simulate (default: the whole drive)")
    p.add_argument("--out", required=True, metavar="RUN.mcap", help="recording to write")
    p.add_argument("--truth", metavar="TRUTH.tum", help="also write the true trajectory (TUM)")
    p.add_argument("--config", metavar="radar.toml", help="radar configuration (TOML)")
    p.add_argument("--compression", choices=("none", "zstd", "lz4"), default="none",
                   help="chunk compression (default none: damaged chunks can be salvaged)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    return p


def _fmt_bytes(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n} B"  # pragma: no cover


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from k2pi import Simulator
    from k2pi.config import load_radar_config
    from k2pi.recording import RecordingWriter
    from k2pi.trajectory_io import TrajectoryWriter

    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise InvalidInputError(f"--duration must be a positive number of seconds, got {args.duration}")
    config = load_radar_config(args.config) if args.config else None
    started = time.perf_counter()
    sim = Simulator(args.scenario, seed=args.seed, config=config)
    cfg = sim.config
    drive_s = float(sim.duration_s)
    duration_s = drive_s if args.duration is None else min(args.duration, drive_s)
    total_revs = max(1, math.ceil(duration_s * cfg.rotation_rate_hz - 1e-9))
    total_revs = min(total_revs, int(getattr(sim, "revolutions", total_revs)))
    out = Path(args.out)
    meta = {
        "scenario": str(sim.scenario_name),
        "seed": str(args.seed),
        "duration_s": repr(duration_s),
        "drive_duration_s": repr(drive_s),
        "scenario_description": str(getattr(sim, "scenario_description", "")),
    }
    revs = 0
    truth_rows = 0
    last_note = started
    truth_writer = None
    if args.truth:  # opened first: a bad --truth path fails before anything is written
        truth_writer = TrajectoryWriter(
            args.truth, "tum",
            comment=f"k2pi simulate {sim.scenario_name} --seed {args.seed}: true "
                    "world_from_vehicle poses (x east, y north, yaw about z up)")
    # A SIGINT/SIGTERM only marks `signals` (checked between revolutions) for the whole of the
    # writing and closing: no signal lands inside a write or inside the closing footer, so an
    # interrupted recording is complete up to its last revolution.
    with stop_on_signals(command="k2pi simulate") as signals:
        try:
            # Chunks by data time only (no wall-clock rule): the same seed gives the same bytes.
            with RecordingWriter(out, cfg, metadata=meta, source="simulator",
                                 compression=args.compression, flush_interval_s=None) as w:
                scene = {"scene_points.npy": sim.scene_points()}
                if hasattr(sim, "walls"):
                    scene["scene_walls.npy"] = sim.walls()
                for name, arr in scene.items():
                    buf = io.BytesIO()
                    np.save(buf, np.asarray(arr), allow_pickle=False)
                    w.add_attachment(name, "application/x-npy", buf.getvalue())
                while revs < total_revs and not signals:
                    rev = sim.next_revolution()
                    if rev is None:
                        break
                    w.write_revolution(rev)
                    if truth_writer is not None and len(rev.truth):
                        truth_writer.write(rev.truth)
                        truth_rows += len(rev.truth)
                    revs += 1
                    now = time.perf_counter()
                    if not args.quiet and now - last_note >= 2.0:
                        last_note = now
                        rate = revs / cfg.rotation_rate_hz / (now - started)
                        print(f"  {revs}/{total_revs} revolutions, "
                              f"{_fmt_bytes(w.bytes_written)}, {rate:.2f}x real time",
                              file=sys.stderr, flush=True)
                messages = w.messages_written
                by_topic = dict(w.messages_by_topic)
        finally:
            if truth_writer is not None:
                truth_writer.close()
        interrupted = bool(signals)
    elapsed = time.perf_counter() - started
    sim_s = revs / cfg.rotation_rate_hz
    size = out.stat().st_size
    print(f"simulated {sim.scenario_name} (seed {args.seed}): {revs} revolutions, {sim_s:.1f} s "
          f"of drive in {elapsed:.1f} s ({sim_s / elapsed:.2f}x real time)")
    print(f"wrote {out}: {messages} messages, {_fmt_bytes(size)}, "
          + ", ".join(f"{t} {n}" for t, n in by_topic.items()))
    if args.truth:
        print(f"wrote {args.truth}: {truth_rows} true poses (TUM)")
    if interrupted:
        print(f"interrupted after {revs} revolutions; {out} is closed and readable",
              file=sys.stderr)
        return 130
    return 0
