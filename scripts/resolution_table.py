"""Measures each window's two-target resolution for docs/signal-processing.md: the smallest
separation at which two equal targets show a dip of at least 3 dB between them for every
relative phase (16 phases × 4 positions on the bin grid, noise-free, zero padding 16), with
the same measurement as tests/test_range_processing.py.

    python scripts/resolution_table.py
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import numpy as np  # noqa: E402

import k2pi  # noqa: E402
from test_range_processing import worst_dip_db  # noqa: E402

WINDOWS = ["rect", "hann", "hamming", "blackman", "blackman-harris", "kaiser:6", "kaiser:8.6"]


def main() -> None:
    print("| window | side lobe (dB) | ENBW (bins) | worst dip at 2 m | at 3 m | resolved (≥3 dB, all phases) from |")
    print("|---|---|---|---|---|---|")
    for w in WINDOWS:
        info = k2pi.window_info(w, 512)
        seps = np.round(np.arange(1.0, 4.01, 0.05), 2)
        dips = np.array([worst_dip_db(w, s) for s in seps])
        ok = dips >= 3.0
        # smallest separation from which every larger one (to 4 m) is also resolved
        first = next((s for i, s in enumerate(seps) if ok[i:].all()), None)
        d2 = worst_dip_db(w, 2.0)
        d3 = worst_dip_db(w, 3.0)
        print(f"| {w} | {info['peak_sidelobe_db']:.1f} | {info['enbw_bins']:.2f} | {d2:.1f} dB | {d3:.1f} dB | {first} m |")


if __name__ == "__main__":
    main()
