"""matplotlib figures of radar images (optional extra: ``pip install k2pi[plot]``).

matplotlib is imported inside the functions. Every figure has axes in metres, a colour bar
with the power unit, empty cells (NaN) drawn in a separate colour, a white cross at the
radar, and (integrated images) the dead-reckoned track and a scale bar.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from k2pi._core import CartesianPlan
from k2pi.imaging import IntegratedImage, PolarScan

_EMPTY_COLOUR = "#1b2a4a"


def _figure(figsize: tuple[float, float] = (8.0, 7.2)) -> tuple[Any, Any]:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=figsize, dpi=110)
    return fig, ax


def _limits(image: np.ndarray) -> tuple[float, float]:
    finite = image[np.isfinite(image)]
    if finite.size == 0:
        return 0.0, 1.0
    lo, hi = np.percentile(finite, [2.0, 99.8])
    if hi <= lo:
        hi = lo + 1.0
    return float(lo), float(hi)


def _show(ax: Any, fig: Any, image: np.ndarray, extent: tuple[float, float, float, float], unit: str) -> Any:
    import matplotlib.pyplot as plt

    cmap = plt.get_cmap("gray").with_extremes(bad=_EMPTY_COLOUR)
    lo, hi = _limits(image)
    im = ax.imshow(
        np.ma.masked_invalid(image), cmap=cmap, vmin=lo, vmax=hi, extent=extent, origin="upper", interpolation="nearest"
    )
    cb = fig.colorbar(im, ax=ax, fraction=0.046, pad=0.03)
    cb.set_label(unit)
    ax.set_aspect("equal")
    return im


def _cross(ax: Any, x: float, y: float, size_m: float) -> None:
    ax.plot([x - size_m, x + size_m], [y, y], color="white", lw=2.0)
    ax.plot([x, x], [y - size_m, y + size_m], color="white", lw=2.0)


def _scale_bar(ax: Any, span_m: float) -> None:
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    nice = [1, 2, 5, 10, 20, 25, 50, 100, 200, 500]
    length = max([n for n in nice if n <= span_m / 5] or [1])
    bar = AnchoredSizeBar(
        ax.transData, length, f"{length} m", "lower right", pad=0.6, color="yellow", frameon=False, size_vertical=span_m / 250
    )
    ax.add_artist(bar)


def _unit(scan: PolarScan | None) -> str:
    if scan is None:
        return "power (dB)"
    u = scan.metadata.get("power_unit", "dB")
    return "power (dB)" if u == "dB" else f"power ({u})"


def _save(fig: Any, path: str | Path | None) -> Any:
    if path is not None:
        fig.savefig(path, bbox_inches="tight")
        import matplotlib.pyplot as plt

        plt.close(fig)
    return fig


def plot_ppi(
    scan: PolarScan, path: str | Path | None = None, *, width: int = 800, max_range_m: float | None = None, title: str | None = None
) -> Any:
    """The PPI (paper Fig. 3): the scan drawn around the radar, radar referenced (vehicle
    forward up), with a white cross at the radar. Returns the figure (saved if ``path``)."""
    r_max = float(scan.range_m[-1]) if max_range_m is None else float(max_range_m)
    cell = 2.0 * r_max / width
    plan = scan.plan(width, cell, frame="vehicle", gate_max_m=r_max)
    image = plan.apply(scan.power)
    half = width * cell / 2.0
    fig, ax = _figure()
    _show(ax, fig, image, (-half, half, -half, half), _unit(scan))
    _cross(ax, 0.0, 0.0, r_max / 25.0)
    ax.set_xlabel("right of the vehicle (m)")
    ax.set_ylabel("ahead of the vehicle (m)")
    ax.set_title(title or f"PPI, radar referenced — {scan.metadata.get('source', 'scan')}")
    return _save(fig, path)


def plot_cartesian(
    image: np.ndarray,
    plan: CartesianPlan,
    path: str | Path | None = None,
    *,
    title: str = "Cartesian image",
    unit: str = "power (dB)",
    radar_xy_m: tuple[float, float] | None = (0.0, 0.0),
) -> Any:
    """A Cartesian image made by ``plan`` (either frame), axes in metres of that frame."""
    c = plan.cell_m
    cx, cy = plan.centre_m
    hw, hh = plan.width * c / 2.0, plan.height * c / 2.0
    fig, ax = _figure()
    if plan.frame == "world":
        extent = (cx - hw, cx + hw, cy - hh, cy + hh)
        ax.set_xlabel("east (m)")
        ax.set_ylabel("north (m)")
        rx, ry = radar_xy_m if radar_xy_m is not None else (np.nan, np.nan)
    else:
        # Image right = vehicle −y, up = vehicle +x.
        extent = (-cy - hw, -cy + hw, cx - hh, cx + hh)
        ax.set_xlabel("right of the vehicle (m)")
        ax.set_ylabel("ahead of the vehicle (m)")
        rx, ry = (-radar_xy_m[1], radar_xy_m[0]) if radar_xy_m is not None else (np.nan, np.nan)
    _show(ax, fig, image, extent, unit)
    if radar_xy_m is not None:
        _cross(ax, rx, ry, max(hw, hh) / 25.0)
    _scale_bar(ax, 2 * hw)
    ax.set_title(title)
    return _save(fig, path)


def plot_integrated(
    result: IntegratedImage,
    path: str | Path | None = None,
    *,
    title: str | None = None,
    unit: str = "mean power (dB)",
    track_label: str = "dead-reckoned track",
) -> Any:
    """The integrated, north-oriented image (paper Fig. 4) with the track of the scans
    (one dot per scan, white cross at the last one) and a scale bar in metres."""
    integ = result.integrator
    c = integ.cell_m
    cx, cy = integ.centre_m
    hw, hh = integ.width * c / 2.0, integ.height * c / 2.0
    fig, ax = _figure()
    _show(ax, fig, result.mean_db, (cx - hw, cx + hw, cy - hh, cy + hh), unit)
    tr = result.track
    ax.plot(tr[:, 0], tr[:, 1], "-o", color="orangered", ms=3.5, lw=1.5, label=track_label)
    _cross(ax, float(tr[-1, 0]), float(tr[-1, 1]), max(hw, hh) / 25.0)
    _scale_bar(ax, 2 * hw)
    ax.legend(loc="upper right", fontsize=8, framealpha=0.7)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    travelled = float(np.sum(np.hypot(np.diff(tr[:, 0]), np.diff(tr[:, 1]))))
    ax.set_title(title or f"{result.scans_used} scans integrated over {travelled:.1f} m, north up")
    return _save(fig, path)


__all__ = ["plot_ppi", "plot_cartesian", "plot_integrated"]
