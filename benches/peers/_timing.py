"""Shared timing helper of the slam peer scripts: median of repeated calls, one run.

`set_clock("cpu")` times with the calling thread's CPU time (`time.thread_time`) instead of
the wall clock: on the shared, loaded machine the wall clock also counts the time other
processes held the core. Every implementation timed here is single-threaded (pyFFTW and
OpenCV are set to one thread), so the CPU time of the calling thread is all of its work.
"""

from __future__ import annotations

import os
import time
from typing import Any, Callable

_CLOCK: Callable[[], float] = time.perf_counter


def set_clock(name: str) -> str:
    """Select "wall" or "cpu"; returns a line describing the clock and the load average."""
    global _CLOCK
    _CLOCK = time.thread_time if name == "cpu" else time.perf_counter
    what = "thread CPU time" if name == "cpu" else "wall time"
    return f"clock: {what}; load average {tuple(round(v, 2) for v in os.getloadavg())}"


def median_ms(fn: Callable[[], Any], repeats: int, warmup: int = 2) -> tuple[float, Any]:
    out = None
    for _ in range(warmup):
        out = fn()
    ts = []
    for _ in range(repeats):
        t0 = _CLOCK()
        out = fn()
        ts.append(_CLOCK() - t0)
    ts.sort()
    return 1e3 * ts[len(ts) // 2], out


def table(title: str, rows: list[tuple[str, float, str]], k2pi_ms: float) -> None:
    print(f"\n{title}")
    print(f"{'implementation':<46} {'ms':>9} {'ratio to k2pi':>14}  check")
    for name, ms, check in rows:
        print(f"{name:<46} {ms:9.3f} {ms / k2pi_ms:14.2f}  {check}")
