"""Radar-link benchmarks (not tests): run ``python benches/link_throughput.py``.

1. Parse + assemble throughput of the Python Colossus driver, one core, in azimuth messages
   per second: a CTS350-X-shaped stream (400 azimuths/rev, 3768 8-bit bins; 1600 msg/s live)
   and the K2Pi-shaped stream (360 azimuths, 389 bins), fed in 64 KiB chunks (as recv gives
   them) to ColossusParser + RevolutionAssembler. Target: ≥ 50 × 1600 = 80,000 msg/s.
2. Onboard latency, beat frame in → FFT message out: the onboard pipeline (range processing
   with k2pi.RangeProcessor when built in, else a numpy FFT stand-in, named in the output) →
   quantise → Colossus server → loopback TCP → client parser; per-azimuth latency from the
   moment the beat frame is taken to the moment the client has parsed its message.
3. Optional (--load S): several clients at full rate for S seconds; frames dropped, lost.
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time

import numpy as np

from k2pi.link.client import ColossusClient
from k2pi.link.colossus import ColossusParser, Configuration, RevolutionAssembler, encode, encode_fft
from k2pi.link.server import ColossusServer, PowerQuantiser, encoder_count


def make_stream(n_az, n_bins, n_rev, enc):
    rng = np.random.default_rng(20240611)
    cfg = Configuration(n_az, 1752, n_bins, enc, 4000, n_az * 4, 1.0, 0.0)
    frames = [encode(cfg)]
    sweep = 0
    for r in range(n_rev):
        for a in range(n_az):
            bins = rng.integers(0, 256, n_bins, dtype=np.uint8).tobytes()
            frames.append(encode_fft(sweep, a * enc // n_az, 1_700_000_000 + r, a * 1000, bins))
            sweep += 1
    return cfg, b"".join(frames), n_rev * n_az


def bench_parse(n_az, n_bins, n_rev, enc, repeats=5):
    cfg, data, n_msgs = make_stream(n_az, n_bins, n_rev, enc)
    chunk = 65536
    best = math.inf
    for _ in range(repeats):
        parser = ColossusParser(bit_depth=8)
        asm = RevolutionAssembler(cfg)
        revs = 0
        t = time.perf_counter()
        for i in range(0, len(data), chunk):
            parser.feed(data[i:i + chunk])
            for m in parser.messages():
                if m.__class__.__name__ == "FftData" and asm.push(m) is not None:
                    revs += 1
        best = min(best, time.perf_counter() - t)
        assert revs == n_rev and parser.stats.dropped == 0, (revs, parser.stats)
    return n_msgs / best, len(data) / best / 1e6


class _NumpyRange:
    """Stand-in when k2pi.RangeProcessor is not built in: Hann window, rfft, dB, gate."""

    name = "numpy rfft stand-in"

    def __init__(self, n, lo, hi):
        self.w = (0.5 - 0.5 * np.cos(2 * np.pi * np.arange(n) / n)).astype(np.float32)
        self.lo, self.hi = lo, hi

    def process(self, beats, v=None):
        x = np.fft.rfft(beats[:, 0, :].astype(np.float32) * self.w, axis=-1)[:, self.lo:self.hi]
        return (10 * np.log10(np.abs(x) ** 2 + 1e-12)).astype(np.float32)


def bench_latency(n_rev=3):
    import k2pi

    cfgr = k2pi.RadarConfig()
    n_az, n = cfgr.azimuths_per_revolution, cfgr.samples_per_ramp
    if hasattr(k2pi, "RangeProcessor"):
        proc = k2pi.RangeProcessor(cfgr)
        name = "k2pi.RangeProcessor"
        n_bins = len(proc.range_axis_m)
    else:
        proc = _NumpyRange(n, 3, 101)
        name = proc.name
        n_bins = 98
    rng = np.random.default_rng(20240611)
    beats = rng.normal(2048, 6, (n_az, 2, n)).astype(np.int16)
    cfg = Configuration(n_az, 10000, n_bins, 5760, 1000, n_az, 1.0, 3.0)
    q = PowerQuantiser(8)
    t_in = {}
    lat = []
    with ColossusServer(cfg, port=0) as srv:
        client = ColossusClient(*srv.address, idle_timeout_s=5.0)
        done = threading.Event()

        def rx():
            for m in client.messages(max_connects=1):
                if m.__class__.__name__ == "FftData":
                    t0 = t_in.get(m.sweep_counter)
                    if t0 is not None:
                        lat.append(time.perf_counter() - t0)
                    if len(lat) >= n_rev * n_az:
                        client.stop()
            done.set()

        th = threading.Thread(target=rx, daemon=True)
        th.start()
        while srv.n_clients < 1:
            time.sleep(0.01)
        time.sleep(0.2)
        dwell = 1.0 / n_az
        wall0 = time.perf_counter()
        k = 0
        for r in range(n_rev):
            for a in range(n_az):
                due = wall0 + k * dwell
                while time.perf_counter() < due:
                    time.sleep(max(0.0, due - time.perf_counter() - 2e-4))
                t0 = time.perf_counter()  # the beat frame comes in
                t_in[k & 0xFFFF] = t0
                power = proc.process(beats[a:a + 1], np.zeros(1))
                srv.publish_azimuth(1.7e9 + k * dwell, encoder_count(a * 2 * math.pi / n_az, 5760),
                                    q.to_counts(power[0]))
                k += 1
        done.wait(5)
    lat_ms = np.array(lat) * 1e3
    return name, n_bins, lat_ms


def bench_load(seconds, n_clients=3, n_az=400, n_bins=3768):
    cfg = Configuration(n_az, 1752, n_bins, 5600, 4000, 1600, 1.0, 0.0)
    payload = np.arange(n_bins, dtype=np.uint16).astype(np.uint8).tobytes()
    with ColossusServer(cfg, port=0, queue_frames=4096) as srv:
        clients = [ColossusClient(*srv.address, idle_timeout_s=5.0) for _ in range(n_clients)]
        counts = [0] * n_clients

        def rx(i, c):
            for _ in c.revolutions(max_connects=1):
                counts[i] += 1

        ths = [threading.Thread(target=rx, args=(i, c), daemon=True) for i, c in enumerate(clients)]
        for t in ths:
            t.start()
        while srv.n_clients < n_clients:
            time.sleep(0.01)
        time.sleep(0.2)
        n = int(seconds * 1600)
        wall0 = time.perf_counter()
        for k in range(n):
            due = wall0 + k / 1600.0
            d = due - time.perf_counter()
            if d > 0:
                time.sleep(d)
            srv.publish_azimuth(1.7e9 + k / 1600.0, (k % n_az) * 5600 // n_az, payload)
        lag = time.perf_counter() - (wall0 + n / 1600.0)
        time.sleep(1.0)
        for c in clients:
            c.stop()
        for t in ths:
            t.join(3)
        return {"azimuths": n, "revolutions_per_client": counts, "publisher_lag_s": round(lag, 3),
                "frames_dropped": srv.stats.frames_dropped,
                "lost_packets": [c.stats.assembler.lost_packets for c in clients],
                "parser_dropped": [c.stats.parser.dropped for c in clients]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--load", type=float, default=0.0, help="seconds of multi-client load")
    ap.add_argument("--clients", type=int, default=3)
    args = ap.parse_args(argv)
    print("| stream | azimuths | bins | msg/s | MB/s | × 1600 msg/s |")
    print("|---|---|---|---|---|---|")
    for label, az, bins, rev, enc in (("CTS350-X-shaped", 400, 3768, 10, 5600),
                                      ("K2Pi-shaped", 360, 389, 20, 5760),
                                      ("small (100 bins)", 400, 100, 20, 5600)):
        rate, mbs = bench_parse(az, bins, rev, enc)
        print(f"| {label} | {az} | {bins} | {rate:,.0f} | {mbs:,.0f} | {rate / 1600:.0f}× |")
    name, n_bins, lat = bench_latency()
    print(f"\nonboard latency, beat frame in → client parsed ({name}, {n_bins} bins, "
          f"{lat.size} azimuths at 360/s over loopback): p50 {np.median(lat):.3f} ms, "
          f"p99 {np.percentile(lat, 99):.3f} ms, max {lat.max():.3f} ms")
    if args.load > 0:
        print(f"\nload, {args.clients} clients × 1600 msg/s × 3768 bins for {args.load:.0f} s:",
              bench_load(args.load, args.clients))
    return 0


if __name__ == "__main__":
    sys.exit(main())
