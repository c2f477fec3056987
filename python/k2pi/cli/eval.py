"""``k2pi eval EST.tum GT.tum``: ATE, RPE and KITTI drift of a trajectory against a ground truth."""

from __future__ import annotations

import argparse
import json


def add_parser(sub: argparse._SubParsersAction, name: str) -> argparse.ArgumentParser:
    p = sub.add_parser(name, help="trajectory metrics (ATE, RPE, KITTI drift) against a TUM ground truth")
    p.add_argument("estimate", help="estimated trajectory, TUM format")
    p.add_argument("ground_truth", help="ground-truth trajectory, TUM format")
    p.add_argument("--align", choices=["se3", "se2", "none"], default="se3", help="ATE alignment (no scale)")
    p.add_argument("--max-dt", type=float, default=0.02, help="association tolerance, s (default 0.02)")
    p.add_argument("--rpe-delta", type=int, default=1, help="RPE frame spacing (default 1)")
    p.add_argument("--json", metavar="PATH", help="also write the metrics as JSON")
    return p


def run(args: argparse.Namespace) -> int:
    from k2pi.evaluation import evaluate_files

    m = evaluate_files(
        args.estimate, args.ground_truth, align_mode=args.align, max_dt_s=args.max_dt, rpe_delta=args.rpe_delta
    )
    a, r, k = m["ate"], m["rpe"], m["kitti"]
    print(f"poses          {m['associated']} associated of {m['estimated']}, path {m['path_length_m']:.1f} m")
    print(f"ATE ({m['align']})      RMSE {a['rmse_m']:.4f} m  mean {a['mean_m']:.4f}  max {a['max_m']:.4f}")
    print(
        f"RPE (Δ={r['delta_frames']})      translation RMSE {r['translation_rmse_m']:.4f} m  "
        f"rotation RMSE {r['rotation_rmse_deg']:.4f} deg"
    )
    if k["n_segments"]:
        print(
            f"KITTI drift    translation {k['translation_pct']:.3f} %  rotation {k['rotation_deg_per_m']:.5f} deg/m"
            f"  ({k['n_segments']} segments)"
        )
    else:
        print("KITTI drift    n/a (path shorter than 100 m)")
    print(f"end-point      {m['final_position_error_m']:.4f} m")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(m, fh, indent=2)
    return 0
