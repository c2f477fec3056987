"""``k2pi image RUN --out DIR``: the pictures of the paper's §3 for a run.

``RUN`` is a k2pi recording (``.mcap``, docs/recording.md) or a folder of real polar scans
(Oxford Radar RobotCar ``radar/`` folder or its parent, a RADIATE sequence, or RAS6 frames).
For a recording, each revolution's range spectra are used when recorded, otherwise its beat
samples go through ``k2pi.RangeProcessor``; the poses come from a ``k2pi.DeadReckoner`` fed
with the recording's odometer and compass, composed with the radar's mount offset. Written to ``DIR``: ``ppi.png`` (the last scan, radar
referenced, cross at the radar), ``cartesian.png`` (the last scan, Cartesian, radar
referenced) and, where poses are known, ``integrated.png`` (the last ``--scans`` scans
integrated north-up in linear power, with the track and a scale bar).

Poses of real data: Oxford's ``gt/radar_odometry.csv`` beside ``radar/`` is chained into a
trajectory, with the row convention that ``tests/test_oxford_odometry.py`` establishes against
the GPS track (a row is newer_from_older with the x axis reversed). Without poses no
integrated image is written (said on stdout).
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

from k2pi.errors import InvalidInputError


def add_parser(sub: argparse._SubParsersAction, name: str) -> argparse.ArgumentParser:
    p = sub.add_parser(name, help="write PPI, Cartesian and integrated images of a run")
    p.add_argument("run", help="a k2pi recording (.mcap) or a folder of real polar scans (Oxford, RADIATE, RAS6)")
    p.add_argument("--out", required=True, help="output folder (created)")
    p.add_argument("--width", type=int, default=1024, help="Cartesian image width in cells (default 1024)")
    p.add_argument("--cell-m", type=float, default=None, help="cell size (m); default: max range / (width/2)")
    p.add_argument("--scans", type=int, default=10, help="scans to integrate (default 10)")
    p.add_argument("--distance-m", type=float, default=None, help="integrate over this distance instead")
    return p


def _oxford_poses(run: Path, scans: list) -> object | None:
    """A pose function world_from_vehicle(t_s) from Oxford's ground-truth radar odometry."""
    root = run if (run / "gt").is_dir() else run.parent
    gt = root / "gt" / "radar_odometry.csv"
    if not gt.is_file():
        return None
    rel: dict[int, tuple[int, float, float, float]] = {}
    with gt.open() as fh:
        for row in csv.DictReader(fh):
            dst = int(row["destination_radar_timestamp"])
            src = int(row["source_radar_timestamp"])
            # Convention established against GPS in tests/test_oxford_odometry.py: a row is
            # newer_from_older, expressed with the vehicle x axis reversed; as k2pi
            # older_from_newer that is R(π)·inverse(row)·R(π)⁻¹.
            x, y, yaw = float(row["x"]), float(row["y"]), float(row["yaw"])
            c, s = np.cos(yaw), np.sin(yaw)
            rel[dst] = (src, c * x + s * y, -s * x + c * y, -yaw)
    t0_us = round(scans[0].metadata["t0_unix_s"] * 1e6)
    first = int(Path(scans[0].metadata["file"]).stem)
    times, poses = [first], [np.zeros(3)]
    t_last_needed = round((scans[-1].t_s[-1] + scans[0].metadata["t0_unix_s"]) * 1e6)
    cur = first
    while cur in rel and times[-1] <= t_last_needed:
        src, dx, dy, dyaw = rel[cur]
        x, y, yaw = poses[-1]
        c, s = np.cos(yaw), np.sin(yaw)
        poses.append(np.array([x + c * dx - s * dy, y + s * dx + c * dy, yaw + dyaw]))
        times.append(src)
        cur = src
    if len(times) < 2 or times[-1] <= t_last_needed:
        return None
    t_s = (np.array(times, dtype=np.float64) - t0_us) * 1e-6
    p = np.array(poses)

    def world_from_vehicle(t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=np.float64)
        if np.any(t < t_s[0]) or np.any(t > t_s[-1]):
            raise InvalidInputError(f"pose requested outside the ground-truth span {t_s[0]:.3f}..{t_s[-1]:.3f} s")
        return np.stack([np.interp(t, t_s, p[:, 0]), np.interp(t, t_s, p[:, 1]), np.interp(t, t_s, p[:, 2])], axis=-1)

    return world_from_vehicle


def _recording_scans(path: Path, keep: int) -> tuple[list, object, tuple[float, float, float]]:
    """(the last ``keep`` scans, a DeadReckoner, vehicle_from_radar) of a k2pi recording."""
    import k2pi
    from k2pi.imaging import scan_from_revolution

    rec = k2pi.Recording(path)
    try:
        cfg = rec.config
        processor = None
        scans: list = []
        for rev in rec.revolutions():
            if rev.spectra is not None and rev.spectra.shape[0] >= 2:
                scans.append(
                    k2pi.PolarScan(
                        t_s=np.ascontiguousarray(rev.spectrum_t_s, dtype=np.float64),
                        azimuth_rad=np.ascontiguousarray(rev.spectrum_azimuth_rad, dtype=np.float64),
                        range_m=np.ascontiguousarray(rev.range_axis_m, dtype=np.float64),
                        power=np.ascontiguousarray(rev.spectra, dtype=np.float32),
                        metadata={"source": "k2pi-recording", "power_unit": "dB", "db_per_unit": 1.0, "revolution": rev.index},
                    )
                )
            else:
                if processor is None:
                    if not hasattr(k2pi, "RangeProcessor"):
                        raise InvalidInputError(f"{path}: no range spectra recorded and k2pi.RangeProcessor is not available")
                    processor = k2pi.RangeProcessor(cfg)
                power = processor.process(rev.beats)
                scans.append(scan_from_revolution(rev, power, processor.range_axis_m))
            scans = scans[-keep:]
        odo, comp = rec.odometer(), rec.compass()
    finally:
        rec.close()
    if not scans:
        raise InvalidInputError(f"{path}: no revolutions")
    if odo.size == 0 or comp.size == 0:
        raise InvalidInputError(f"{path}: no odometer or compass messages: cannot dead-reckon")
    t0 = float(min(odo["t_s"][0], comp["t_s"][0]))
    dr = k2pi.DeadReckoner(t0)
    dr.push_streams(
        np.ascontiguousarray(odo["t_s"], dtype=np.float64),
        np.ascontiguousarray(odo["distance_m"], dtype=np.float64),
        np.ascontiguousarray(comp["t_s"], dtype=np.float64),
        np.ascontiguousarray(comp["heading_rad"], dtype=np.float64),
    )
    mount = (float(cfg.mount_x_m), float(cfg.mount_y_m), 0.0)
    return scans, dr, mount


def run(args: argparse.Namespace) -> int:
    from k2pi import plot
    from k2pi.datasets import load_folder
    from k2pi.imaging import integrate_scans

    run_dir = Path(args.run)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if run_dir.is_file():
        scans, dr, mount = _recording_scans(run_dir, max(args.scans, 1) + 50)
        last = scans[-1]
        plot.plot_ppi(last, out / "ppi.png")
        r_max = float(last.range_m[-1])
        cell = args.cell_m if args.cell_m else 2.0 * r_max / args.width
        plan = last.plan(args.width, cell, frame="vehicle")
        plot.plot_cartesian(plan.apply(last.power), plan, out / "cartesian.png", title="Cartesian, radar referenced")
        # Only scans whose azimuth times the dead reckoning covers.
        t0, t1 = dr.span_s
        usable = [s for s in scans if s.t_s[0] >= t0 and s.t_s[-1] <= t1]
        if not usable:
            raise InvalidInputError(f"{run_dir}: the odometer/compass span {t0:.2f}..{t1:.2f} s covers no scan")
        res = integrate_scans(
            usable, dr, width=args.width, cell_m=cell, n_scans=args.scans, distance_m=args.distance_m, vehicle_from_radar=mount
        )
        plot.plot_integrated(res, out / "integrated.png")
        print(f"wrote ppi.png, cartesian.png, integrated.png to {out}")
        return 0
    scans = load_folder(run_dir)
    last = scans[-1]
    r_max = float(last.range_m[-1])
    cell = args.cell_m if args.cell_m else 2.0 * r_max / args.width
    plot.plot_ppi(last, out / "ppi.png")
    plan = last.plan(args.width, cell, frame="vehicle")
    plot.plot_cartesian(
        plan.apply(last.power),
        plan,
        out / "cartesian.png",
        title=f"Cartesian, radar referenced — {last.metadata.get('source')}",
        unit=f"power ({last.metadata.get('power_unit')})",
    )
    written = ["ppi.png", "cartesian.png"]
    poses = _oxford_poses(run_dir, scans) if last.metadata.get("source") == "oxford-radar-robotcar" else None
    if poses is not None and len(scans) > 1:
        res = integrate_scans(
            scans, poses, width=args.width, cell_m=cell, n_scans=args.scans, distance_m=args.distance_m
        )
        plot.plot_integrated(res, out / "integrated.png", track_label="track (Oxford ground-truth odometry)")
        written.append("integrated.png")
    else:
        print("no poses for this run: integrated image not written")
    print(f"wrote {', '.join(written)} to {out}")
    return 0
