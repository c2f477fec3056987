"""``k2pi demo --out demo/ [--scenario park] [--seed N] [--duration S]``: the whole chain in
one command. Simulates a drive (``k2pi.Simulator``), runs the Scan-SLAM pipeline on it
(``k2pi.pipeline.ScanSlam``, the same code as ``k2pi process``), evaluates the trajectory
against the simulator's truth and writes the map, the trajectories, ``fig5.png`` and
``report.json`` (see ``k2pi process``). ``--record`` also writes the simulated drive as a
recording (``run.mcap``) that ``k2pi process`` reads back.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np


def add_parser(sub: argparse._SubParsersAction, name: str) -> argparse.ArgumentParser:
    p = sub.add_parser(name, help="simulate a drive, run Scan-SLAM on it, evaluate, write map and figures")
    p.add_argument("--out", required=True, help="output folder (created)")
    p.add_argument("--scenario", default="park", help="park, street, field or a scenario TOML (default park)")
    p.add_argument("--seed", type=int, default=1, help="simulator seed (default 1)")
    p.add_argument("--duration", type=float, default=None, help="simulate only the first S seconds")
    p.add_argument("--config", help="TOML with pipeline tables (see k2pi dump-config)")
    p.add_argument("--record", action="store_true", help="also write the simulated drive to OUT/run.mcap")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    return p


def run(args: argparse.Namespace) -> int:
    from k2pi import Simulator
    from k2pi.cli.process import Progress, load_pipeline_config, print_summary, write_outputs
    from k2pi.pipeline import ScanSlam, iter_limited

    cfg = load_pipeline_config(args.config)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    sim = Simulator(args.scenario, seed=args.seed)
    total = sim.duration_s if args.duration is None else min(sim.duration_s, args.duration)
    print(f"k2pi demo: scenario {sim.scenario_name!r} seed {args.seed}, {total:.0f} s of drive", flush=True)
    slam = ScanSlam(sim.config, cfg)
    gps: list[np.ndarray] = []
    writer = None
    if args.record:
        from k2pi.recording import RecordingWriter

        writer = RecordingWriter(out / "run.mcap", sim.config, source=f"k2pi demo {sim.scenario_name} seed {args.seed}")
    t_sim = 0.0
    t_wall = time.perf_counter()
    progress = Progress(total, args.quiet)

    def revs():
        nonlocal t_sim
        it = iter_limited(sim, args.duration)
        while True:
            t0 = time.perf_counter()
            r = next(it, None)
            t_sim += time.perf_counter() - t0
            if r is None:
                return
            if len(r.gps):
                gps.append(np.asarray(r.gps))
            if writer is not None:
                writer.write_revolution(r)
            yield r

    error = None
    try:
        slam.run(revs(), progress)
    except Exception as exc:  # noqa: BLE001 - still write what was computed
        error = f"{type(exc).__name__}: {exc}"
    finally:
        if writer is not None:
            writer.close()
    progress.done()
    wall = time.perf_counter() - t_wall
    report = write_outputs(
        slam, out, gps=np.concatenate(gps) if gps else None,
        source=f"simulator:{sim.scenario_name}:seed{args.seed}", wall_s=wall - t_sim, error=error,
        extra={"simulation_s": round(t_sim, 3), "scenario": sim.scenario_name, "seed": args.seed,
               "total_wall_time_s": round(wall, 3)},
        scene=sim.scene_points(),
    )
    print(f"simulation {t_sim:.1f} s, processing {wall - t_sim:.1f} s (wall time, this machine)")
    print_summary(report, out)
    return 0 if error is None else 1
