#!/usr/bin/env python3
"""Soak test of the live path: an hour of stream through ``k2pi serve`` → ``k2pi live --record``,
sampling the resident memory of every process. Not part of the pytest suite (it takes
stream_s / rate of wall clock: 6 minutes for an hour at 10×).

    python scripts/live_soak.py --out /tmp/soak [--stream-s 3600] [--rate 10] [--seed 0]
                                [--source loop|laps] [--recording RUN.mcap] [--no-record]
                                [--sample-s 2]

1. The source, an hour-long drive round the park's closed loop road (one lap ≈ 327 s, each
   lap starting and ending at rest at the same point):
   - ``--source loop`` (default): one lap simulated with ``k2pi simulate park`` to
     ``OUT/lap.mcap`` and replayed ``ceil(stream_s / lap)`` times in a row by
     ``k2pi serve --loop`` (each pass shifted in time by the lap's span). Every lap carries
     the same noise; 1/11 of the simulation cost.
   - ``--source laps``: the ``laps`` key of the scenario's ``[trajectory]`` table
     (docs/scenarios.md): the whole drive simulated to ``OUT/hour.mcap`` (≈ 2.8 GB for an
     hour), fresh noise on every lap.
   - ``--recording RUN.mcap``: serve an existing recording (with ``--loop-passes N``).
2. ``k2pi serve SOURCE --rate R --wait-client 60 --clients 2 [--loop N]`` and
   ``k2pi live --once --record OUT/rec.mcap --out OUT/live`` (its recorder is a child process).
3. Every ``--sample-s`` of wall clock: VmRSS of serve, live and the recorder (/proc, or psutil
   when installed), the stream time reached (the last line of ``OUT/live/live_revolutions.csv``)
   and the load average → ``OUT/rss.csv``.
4. ``OUT/summary.json`` (printed): RSS of each process at 1, 10 and 60 min of stream and at its
   peak (overall, and while streaming: the final outputs come after), the growth of each RSS
   from 10 min to the end of the stream (MB per hour of stream, a least-squares slope), live's counts (received / processed / skipped / latency) and the recording's,
   the landmark frames at the end and those created in each 10 min of stream (from
   ``OUT/live/steps.jsonl``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PARK = REPO / "crates" / "k2pi-core" / "scenarios" / "park.toml"


def rss_mb(pid: int) -> float | None:
    try:
        import psutil  # type: ignore[import-not-found]

        return psutil.Process(pid).memory_info().rss / 2**20
    except ImportError:
        pass
    except Exception:  # noqa: BLE001 - the process is gone
        return None
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def cpu_s(pid: int | None) -> float | None:
    """User + system CPU time of a process so far (/proc/PID/stat), seconds."""
    if pid is None:
        return None
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def children(pid: int) -> list[int]:
    out = []
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{tid}/children", encoding="ascii") as fh:
                out += [int(x) for x in fh.read().split()]
    except OSError:
        pass
    return out


def last_stream_t(csv_path: Path) -> tuple[float | None, int]:
    """(t_s of the last revolution written, number of lines) of live_revolutions.csv."""
    try:
        with open(csv_path, "rb") as fh:
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(0, size - 4096))
            tail = fh.read().decode("utf-8", "replace").splitlines()
    except OSError:
        return None, 0
    for line in reversed(tail):
        parts = line.split(",")
        if len(parts) >= 2 and re.fullmatch(r"\d+", parts[0]):
            return float(parts[1]), int(parts[0]) + 1
    return None, 0


def laps_scenario(out: Path, stream_s: float) -> tuple[Path, int]:
    import k2pi

    text = PARK.read_text()
    lap_s = k2pi.Simulator(str(PARK), seed=0).duration_s
    laps = max(1, math.ceil(stream_s / lap_s))
    new, n = re.subn(r"(?m)^laps\s*=\s*\d+\s*$", f"laps = {laps}", text)
    if n != 1:
        raise SystemExit(f"{PARK}: no single 'laps = N' line in [trajectory]")
    path = out / "park_laps.toml"
    path.write_text(new.replace('name = "park"', 'name = "park-laps"'))
    return path, laps


def at(samples: list[dict], key: str, stream_s: float) -> float | None:
    """RSS ``key`` at the first sample whose stream time is ≥ stream_s."""
    for s in samples:
        if s["stream_s"] is not None and s["stream_s"] >= stream_s and s[key] is not None:
            return round(s[key], 1)
    return None


def slope_mb_per_h(samples: list[dict], key: str, from_s: float) -> float | None:
    """Least-squares growth of ``key`` per hour of stream, from ``from_s`` of stream to the
    end of the stream (the samples taken after the last revolution, while the final outputs
    are written at a fixed stream time, are not growth over the run and are left out)."""
    end = max((s["stream_s"] for s in samples if s["stream_s"] is not None), default=None)
    pts = [(s["stream_s"], s[key]) for s in samples
           if s["stream_s"] is not None and from_s <= s["stream_s"] < (end or 0.0) - 5.0
           and s[key] is not None]
    if len(pts) < 3:
        return None
    n = len(pts)
    mx = sum(p[0] for p in pts) / n
    my = sum(p[1] for p in pts) / n
    sxx = sum((p[0] - mx) ** 2 for p in pts)
    if sxx <= 0:
        return None
    return round(sum((p[0] - mx) * (p[1] - my) for p in pts) / sxx * 3600.0, 1)


def frames_by_window(steps_path: Path, window_s: float = 600.0) -> list[int] | None:
    """Landmark frames created in each ``window_s`` of stream (from ``steps.jsonl``, the
    pipeline's per-revolution log): what grows with the area mapped, flat once the vehicle
    circles ground it has mapped."""
    if not steps_path.is_file():
        return None
    out: list[int] = []
    t_first = None
    with open(steps_path, encoding="utf-8") as fh:
        for line in fh:
            if not line.endswith("\n"):
                break
            d = json.loads(line)
            t_first = d["t_s"] if t_first is None else t_first
            k = int((d["t_s"] - t_first) // window_s)
            out += [0] * (k + 1 - len(out))
            out[k] += d["new_frame"] is not None
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--stream-s", type=float, default=3600.0)
    ap.add_argument("--rate", type=float, default=10.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--source", choices=("loop", "laps"), default="loop")
    ap.add_argument("--recording", type=Path, default=None,
                    help="serve this recording instead of simulating one")
    ap.add_argument("--loop-passes", type=int, default=1,
                    help="with --recording: k2pi serve --loop N")
    ap.add_argument("--no-record", action="store_true", help="k2pi live without --record")
    ap.add_argument("--sample-s", type=float, default=2.0)
    ap.add_argument("--port", type=int, default=7517)
    ap.add_argument("--max-backlog", type=int, default=4)
    args = ap.parse_args(argv)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    k2pi_cmd = [sys.executable, "-m", "k2pi.cli"]

    passes = 1
    if args.recording is not None:
        rec_in, passes = args.recording, args.loop_passes
    elif args.source == "laps":
        scen, laps = laps_scenario(out, args.stream_s)
        rec_in = out / "hour.mcap"
        print(f"simulating {args.stream_s:.0f} s ({laps} laps of the park loop) -> {rec_in}",
              flush=True)
        subprocess.run(k2pi_cmd + ["simulate", str(scen), "--seed", str(args.seed),
                                   "--duration", str(args.stream_s), "--out", str(rec_in),
                                   "--quiet"], check=True)
    else:
        import k2pi

        rec_in = out / "lap.mcap"
        sim = k2pi.Simulator("park", seed=args.seed)
        lap_s = sim.duration_s
        # The recording holds whole revolutions: its span (what --loop shifts each pass by)
        # is revolutions / rate, the lap's last fraction of a revolution (the vehicle coming
        # to rest, a few cm) is not in it.
        span_s = sim.revolutions / sim.config.rotation_rate_hz
        passes = max(1, math.ceil(args.stream_s / span_s - 1e-9))
        if not rec_in.exists():
            print(f"simulating one park lap ({lap_s:.0f} s) -> {rec_in}", flush=True)
            subprocess.run(k2pi_cmd + ["simulate", "park", "--seed", str(args.seed), "--out",
                                       str(rec_in), "--quiet"], check=True)
        print(f"serving it {passes} times in a row", flush=True)
    live_out = out / "live"
    rec_out = out / "rec.mcap"
    radar, sensors = f"127.0.0.1:{args.port}", f"127.0.0.1:{args.port + 1}"
    serve = subprocess.Popen(
        k2pi_cmd + ["serve", str(rec_in), "--rate", str(args.rate), "--port", str(args.port),
                    "--sensor-port", str(args.port + 1), "--wait-client", "60",
                    "--clients", "1" if args.no_record else "2", "--loop", str(passes)],
        stderr=open(out / "serve.err", "w"))  # noqa: SIM115
    time.sleep(1.0)
    live_cmd = k2pi_cmd + ["live", "--radar", radar, "--sensors", sensors, "--out",
                           str(live_out), "--once", "--quiet", "--max-backlog",
                           str(args.max_backlog)]
    if not args.no_record:
        live_cmd += ["--record", str(rec_out)]
    live = subprocess.Popen(live_cmd, stderr=open(out / "live.err", "w"))  # noqa: SIM115
    samples: list[dict] = []
    t0 = time.monotonic()
    rec_pid: int | None = None
    with open(out / "rss.csv", "w", encoding="utf-8") as csv:
        csv.write("wall_s,stream_s,revolutions,rss_serve_mb,rss_live_mb,rss_recorder_mb,"
                  "load1,cpu_serve_s,cpu_live_s,cpu_recorder_s\n")
        while live.poll() is None:
            if rec_pid is None and not args.no_record:
                kids = children(live.pid)
                rec_pid = kids[0] if kids else None
            st, nrev = last_stream_t(live_out / "live_revolutions.csv")
            s = {"wall_s": round(time.monotonic() - t0, 2), "stream_s": st, "revolutions": nrev,
                 "rss_serve_mb": rss_mb(serve.pid), "rss_live_mb": rss_mb(live.pid),
                 "rss_recorder_mb": rss_mb(rec_pid) if rec_pid else None,
                 "load1": os.getloadavg()[0], "cpu_serve_s": cpu_s(serve.pid),
                 "cpu_live_s": cpu_s(live.pid), "cpu_recorder_s": cpu_s(rec_pid)}
            samples.append(s)
            csv.write(",".join("" if v is None else (f"{v:.2f}" if isinstance(v, float)
                                                     else str(v)) for v in s.values()) + "\n")
            csv.flush()
            time.sleep(args.sample_s)
    serve.wait(60)
    rep = {}
    try:
        rep = json.loads((live_out / "report.json").read_text())
    except (OSError, ValueError) as exc:
        rep = {"error": f"no report: {exc}"}
    lv = rep.get("live", {})
    loads = [s["load1"] for s in samples]
    end_s = max((s["stream_s"] or 0.0) for s in samples) if samples else 0.0
    summary = {
        "command": " ".join(sys.argv),
        "stream_s_reached": max((s["stream_s"] or 0.0) for s in samples) if samples else 0.0,
        "wall_s": round(time.monotonic() - t0, 1),
        "load1_min_mean_max": [round(min(loads), 2), round(sum(loads) / len(loads), 2),
                               round(max(loads), 2)] if loads else None,
        "live_exit_code": live.returncode,
        "source": str(rec_in), "passes": passes,
        "cpu_s_at_end": {k: next((s[k] for s in reversed(samples) if s[k] is not None), None)
                         for k in ("cpu_serve_s", "cpu_live_s", "cpu_recorder_s")},
        "rss_mb": {
            k: {"1min": at(samples, k, 60), "10min": at(samples, k, 600),
                "30min": at(samples, k, 1800), "60min": at(samples, k, 3540),
                "peak": round(max((s[k] for s in samples if s[k] is not None), default=0.0), 1),
                "peak_while_streaming": round(max((s[k] for s in samples if s[k] is not None
                                                   and s["stream_s"] is not None
                                                   and s["stream_s"] < end_s - 5.0),
                                                  default=0.0), 1),
                "slope_mb_per_h_after_10min": slope_mb_per_h(samples, k, 600)}
            for k in ("rss_serve_mb", "rss_live_mb", "rss_recorder_mb")},
        "live": {k: lv.get(k) for k in (
            "revolutions_received", "revolutions_processed", "revolutions_skipped",
            "skipped_discarded", "max_waiting", "lost_packets", "partial_revolutions",
            "sensor_messages", "sensor_dropped", "latency", "processing", "glue",
            "prediction_only_processing", "maps_written", "maps_postponed", "map_time_s",
            "cpu_s", "error", "stop_reason")},
        "pipeline": {k: rep.get(k) for k in ("revolutions", "landmark_frames",
                                             "timings_ms_per_revolution")},
        "recording": {k: v for k, v in lv.get("recording", {}).items() if k != "link"},
    }
    summary["landmark_frames_by_10min_of_stream"] = frames_by_window(live_out / "steps.jsonl")
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(json.dumps(summary, indent=1))
    return 0 if live.returncode == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
