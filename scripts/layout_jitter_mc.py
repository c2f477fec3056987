#!/usr/bin/env python3
"""How much of the scan-match error the seeds of a simulated drive share: the check that the
seeds are independent Monte-Carlo runs (run it on a fixed layout and on a layout-jittered one).

With a fixed scene layout (``[scenario] layout_jitter_m = 0``, the built-in ``park``) every seed
sees the same buildings, trees and signs from the same true poses, so the structural part of
each match error is common to all seeds; ``layout_jitter_m`` / ``layout_jitter_deg`` draw the
layout per seed (docs/scenarios.md). This script reads ``park_sweep.py --log`` match logs
(``SCENARIO_seedN_matches.json``) and, for every match key (revolution, revolution of the
reference frame) accepted in every given seed, takes the error of the measured
``frame_from_vehicle`` against the truth in each seed. Per log set it prints:

- the mean over seeds per key: its RMS and largest |value| over the keys, against its standard
  error (std over seeds / √M): if the seeds are independent the RMS of the means is about the
  RMS of the standard errors (ratio ≈ 1) and |mean| > 3 SE on ≈ 1 % of the keys (t, M − 1 dof);
- the intra-class correlation ICC(1) = (MSB − MSW) / (MSB + (M − 1)·MSW) of the one-way
  random-effects model e_ks = shared_k + own_ks: the share of the error variance that all seeds
  have in common (0 for independent runs);
- the correlation of the per-key seed means with those of the first log set, on their common
  keys: near 1 when the shared part is the same in both (then what differs between the two
  sets, e.g. the layout, is not what the seeds share).

    python scripts/layout_jitter_mc.py --seeds 0 1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 \\
        --logs fixed=/tmp/s8_fixed:park --logs jitter=/tmp/s8_jitter:park_jitter
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

AXES = ("x (m)", "y (m)", "yaw (deg)")


def load_errors(folder: Path, scenario: str, seeds: list[int], accepted_only: bool = True) -> dict[tuple[int, int], dict[int, np.ndarray]]:
    """{(revolution, frame revolution): {seed: error (x_m, y_m, yaw_deg)}} of the matches."""
    out: dict[tuple[int, int], dict[int, np.ndarray]] = {}
    for s in seeds:
        path = folder / f"{scenario}_seed{s}_matches.json"
        log = json.loads(path.read_text(encoding="utf-8"))
        for m in log["matches"]:
            if "error" not in m or m.get("age_revolutions") is None or (accepted_only and not m["accepted"]):
                continue
            key = (int(m["revolution"]), int(m["revolution"]) - int(m["age_revolutions"]))
            e = np.array(m["error"], dtype=float)
            e[2] = math.degrees(e[2])
            out.setdefault(key, {})[s] = e
    return out


def shared_error(errors: dict[tuple[int, int], dict[int, np.ndarray]], seeds: list[int]) -> dict[str, Any]:
    """The statistics of the module docstring over the keys present in every seed."""
    keys = sorted(k for k, v in errors.items() if all(s in v for s in seeds))
    m = len(seeds)
    if not keys or m < 2:
        return {"keys": len(keys), "seeds": m}
    e = np.array([[errors[k][s] for s in seeds] for k in keys])  # (K, M, 3)
    mean = e.mean(axis=1)  # (K, 3)
    means = {k: mean[i] for i, k in enumerate(keys)}
    sd = e.std(axis=1, ddof=1)
    se = sd / math.sqrt(m)
    msb = m * mean.var(axis=0, ddof=1)
    msw = (sd**2).mean(axis=0)
    return {
        "keys": len(keys),
        "seeds": m,
        "rms_mean": np.sqrt((mean**2).mean(axis=0)),
        "max_abs_mean": np.abs(mean).max(axis=0),
        "p95_abs_mean": np.percentile(np.abs(mean), 95, axis=0),
        "rms_se": np.sqrt((se**2).mean(axis=0)),
        "median_se": np.median(se, axis=0),
        "beyond_3se": (np.abs(mean) > 3 * se).mean(axis=0),
        "icc": (msb - msw) / (msb + (m - 1) * msw),
        "rms_error": np.sqrt((e**2).mean(axis=(0, 1))),
        "means": means,
    }


def mean_correlation(a: dict[tuple[int, int], np.ndarray], b: dict[tuple[int, int], np.ndarray]) -> tuple[int, np.ndarray]:
    """(common keys, per-axis correlation of two sets' per-key seed means)."""
    keys = sorted(set(a) & set(b))
    if len(keys) < 3:
        return len(keys), np.full(3, math.nan)
    x, y = np.array([a[k] for k in keys]), np.array([b[k] for k in keys])
    return len(keys), np.array([np.corrcoef(x[:, i], y[:, i])[0, 1] for i in range(3)])


def fmt(v: np.ndarray, spec: str = ".4f") -> str:
    return " / ".join(format(float(x), spec) for x in v)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--logs", action="append", required=True, help="LABEL=DIR:SCENARIO (park_sweep.py --log folder and the scenario's file stem); repeat")
    p.add_argument("--seeds", type=int, nargs="+", required=True)
    p.add_argument("--all-matches", action="store_true", help="also the PSR-rejected and gated matches (default: accepted only)")
    a = p.parse_args(argv)
    rows = []
    for spec in a.logs:
        label, _, rest = spec.partition("=")
        folder, _, scenario = rest.rpartition(":")
        if not label or not folder or not scenario:
            raise SystemExit(f"--logs {spec!r}: expected LABEL=DIR:SCENARIO")
        stats = shared_error(load_errors(Path(folder), scenario, a.seeds, not a.all_matches), a.seeds)
        rows.append((label, stats))
    print(f"# shared scan-match error over seeds {a.seeds} ({len(a.seeds)} runs; {'all' if a.all_matches else 'accepted'} matches present in every run); per axis x (m) / y (m) / yaw (deg)")
    print("| logs | keys | RMS error | RMS of the seed mean | RMS standard error | ratio | |seed mean|: 95th pct (max) | keys with seed mean > 3 SE | ICC (shared share of the variance) | corr. of the seed means with the first set (common keys) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for label, st in rows:
        if "rms_mean" not in st:
            print(f"| {label} | {st['keys']} | | | | | | | | |")
            continue
        first = rows[0][1]
        nc, corr = mean_correlation(first["means"], st["means"]) if "means" in first else (0, np.full(3, math.nan))
        print(
            f"| {label} | {st['keys']} | {fmt(st['rms_error'])} | {fmt(st['rms_mean'])} | {fmt(st['rms_se'])} | {fmt(st['rms_mean'] / st['rms_se'], '.2f')} | "
            f"{' / '.join(f'{q:.3f} ({x:.3f})' for q, x in zip(st['p95_abs_mean'], st['max_abs_mean']))} | {fmt(100 * st['beyond_3se'], '.1f')} % | {fmt(st['icc'], '.3f')} | {fmt(corr, '.3f')} ({nc}) |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
