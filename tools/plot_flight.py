#!/usr/bin/env python3
"""Fig. 3-style plots of a flight: height against time from the simulator's truth log(s), ceiling and
boundary drawn, and (given the gateway's flight log) nominal and filtered thrust below.

    python tools/plot_flight.py OUT.png TRUTH.csv [TRUTH2.csv ...] [--gateway-log FLIGHT.csv]

Truth logs: the simulator's CSV (`t,x,y,z,...`, NED, z down, metres). The gateway log's time is Unix time
and the simulator's is its own clock, so the gateway log is aligned with the first truth log on the
moment the height first exceeds 1 m in both.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path
from typing import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

ALIGN_HEIGHT_M = 1.0


def _columns(path: Path) -> dict[str, list[float]]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    out: dict[str, list[float]] = {}
    for row in rows:
        for k, v in row.items():
            try:
                out.setdefault(k, []).append(float(v))
            except (TypeError, ValueError):
                out.setdefault(k, []).append(math.nan)
    return out


def _first_above(t: Sequence[float], heights: Sequence[float], level: float) -> float | None:
    return next((ti for ti, h in zip(t, heights) if h > level), None)


def plot_height(png: str | Path, truth_logs: Mapping[str, str | Path], gateway_log: str | Path | None = None,
                ceiling_m: float = 10.0, boundary_m: float = 9.0) -> Path:
    """Write the plot to `png` and return its path. `truth_logs`: label -> simulator truth CSV."""
    png = Path(png)
    gw = _columns(Path(gateway_log)) if gateway_log else None
    if gw is not None and not gw.get("t"):
        gw = None
    fig, axes = plt.subplots(2 if gw else 1, 1, figsize=(8, 6.5 if gw else 4.5), sharex=True, squeeze=False)
    ax = axes[0][0]
    first: tuple[list[float], list[float]] | None = None
    for label, path in truth_logs.items():
        cols = _columns(Path(path))
        t0 = cols["t"][0] if cols.get("t") else 0.0
        t = [ti - t0 for ti in cols["t"]]
        h = [-z for z in cols["z"]]
        first = first or (t, h)
        ax.plot(t, h, label=f"height, {label}")
    ax.axhline(ceiling_m, color="red", linestyle="-", linewidth=1.2, label=f"ceiling {ceiling_m:g} m")
    ax.axhline(boundary_m, color="orange", linestyle="--", linewidth=1.2, label=f"boundary {boundary_m:g} m")
    ax.set_ylabel("height above home (m)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title("Height (simulator ground truth)")
    if gw is not None:
        tg = gw["t"]
        hg = [-z for z in gw["z"]]
        shift = tg[0]
        if first is not None:
            a, b = _first_above(*first, ALIGN_HEIGHT_M), _first_above(tg, hg, ALIGN_HEIGHT_M)
            if a is not None and b is not None:
                shift = b - a
        t = [ti - shift for ti in tg]
        bx = axes[1][0]
        bx.plot(t, gw["nominal"], label="nominal thrust", linewidth=0.8)
        bx.plot(t, gw["filtered"], label="filtered thrust", linewidth=0.8)
        bx.set_ylabel("normalised thrust")
        bx.grid(True, alpha=0.3)
        bx.legend(loc="upper right", fontsize=8)
    axes[-1][0].set_xlabel("time (s)")
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("png", type=Path)
    ap.add_argument("truth", type=Path, nargs="+", help="simulator truth log(s)")
    ap.add_argument("--gateway-log", type=Path, help="the gateway's flight log CSV")
    args = ap.parse_args(argv)
    print(plot_height(args.png, {p.stem: p for p in args.truth}, args.gateway_log))
    return 0


if __name__ == "__main__":
    sys.exit(main())
