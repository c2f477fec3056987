"""Shared timing helper of the slam peer scripts: median of repeated calls, one run."""

from __future__ import annotations

import time
from typing import Any, Callable


def median_ms(fn: Callable[[], Any], repeats: int, warmup: int = 2) -> tuple[float, Any]:
    out = None
    for _ in range(warmup):
        out = fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    ts.sort()
    return 1e3 * ts[len(ts) // 2], out


def table(title: str, rows: list[tuple[str, float, str]], k2pi_ms: float) -> None:
    print(f"\n{title}")
    print(f"{'implementation':<46} {'ms':>9} {'ratio to k2pi':>14}  check")
    for name, ms, check in rows:
        print(f"{name:<46} {ms:9.3f} {ms / k2pi_ms:14.2f}  {check}")
