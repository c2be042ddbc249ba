"""tools/plot_flight.py's figures, as a reader sees them: titled by the flight (log directory, run, start
time), the time axis trimmed to the flight (not the idle minutes of the tlog before take-off), no label
drawn over another (legends, titles, axis labels, tick labels: bounding boxes after layout), and one
colour meaning one thing across every panel of a figure."""

from __future__ import annotations

import itertools
import struct
from pathlib import Path

import matplotlib.colors as mcolors
import pytest

from test_gateway_plot import SIM_START_S, T0, make_log_dir

from altguard_tools import plot_flight  # noqa: E402
from gateway.mavlink.frames import build_frame  # noqa: E402
from gateway.mavlink.tlog import TlogWriter  # noqa: E402

pytestmark = pytest.mark.slow   # seconds of CPU per test: `make test-fast` leaves it out

IDLE_S = 10.0          # tlog traffic before the flight (a vehicle on the ground, nothing commanded)


def with_idle_tlog(tmp_path: Path) -> Path:
    """The synthetic flight of test_gateway_plot, its tlog beginning IDLE_S earlier (ground, HEARTBEATs)."""
    log_dir = make_log_dir(tmp_path)
    tlog_path = next(log_dir.glob("*.tlog"))
    flight_part = tlog_path.read_bytes()
    with TlogWriter(tlog_path) as w:
        for k in range(int(IDLE_S)):
            hb = struct.pack("<IBBBBB", 0, 2, 12, 0, 3, 3)
            pos = struct.pack("<Iffffff", int((SIM_START_S - IDLE_S + k) * 1000), 0, 0, 0.0, 0, 0, 0)
            w.record_many([build_frame(0, hb, 1, 1, k & 0xFF), build_frame(32, pos, 1, 1, k & 0xFF)],
                          T0 - IDLE_S + k)
    with open(tlog_path, "ab") as f:
        f.write(flight_part)
    return log_dir


@pytest.fixture()
def figures(tmp_path: Path):
    figs = plot_flight.log_dir_figures(with_idle_tlog(tmp_path))
    for fig in figs.values():
        fig.canvas.draw()
    yield figs
    for fig in figs.values():
        plot_flight.plt.close(fig)


def test_both_figures_are_titled_by_the_flight(figures) -> None:
    for fig in figures.values():
        title = fig.get_suptitle()
        assert title.startswith("flight-gateway, run 20260101-000000: flight of ") and " UTC, " in title


def test_the_time_axis_is_the_flight_not_the_idle_tlog(figures) -> None:
    for name, fig in figures.items():
        lo, hi = fig.axes[-1].get_xlim()
        assert lo == 0.0, name
        assert 9.0 <= hi <= 10.0 + plot_flight.PAD_S + 0.1, f"{name}: x to {hi:.1f} s (flight: 10 s)"
        assert hi < IDLE_S + 9.0                                 # the idle seconds before are not shown
    assert figures["flight.png"].axes[0].get_title().startswith("peak height ")


def _text_boxes(fig) -> list[tuple[str, object]]:
    renderer = fig.canvas.get_renderer()
    boxes = [("suptitle", fig._suptitle.get_window_extent(renderer))]
    for i, ax in enumerate(fig.axes):
        legend = ax.get_legend()
        if legend is not None:
            boxes.append((f"legend {i}", legend.get_window_extent(renderer)))
        for what, text in (("title", ax.title), ("ylabel", ax.yaxis.label), ("xlabel", ax.xaxis.label)):
            if text.get_text():
                boxes.append((f"{what} {i}", text.get_window_extent(renderer)))
        boxes.append((f"axes {i}", ax.get_window_extent(renderer)))
        for child in ax.texts:                                  # annotations over the data: none expected
            boxes.append((f"text {i} {child.get_text()!r}", child.get_window_extent(renderer)))
    return boxes


def test_no_label_is_drawn_over_another(figures) -> None:
    for name, fig in figures.items():
        boxes = _text_boxes(fig)
        assert not [b for b in boxes if b[0].startswith("text ")], f"{name}: text drawn over the data"
        for (na, a), (nb, b) in itertools.combinations(boxes, 2):
            if na.startswith("axes") and (nb.startswith(("ylabel", "xlabel", "title")) or nb.startswith("axes")):
                continue                                        # an axis' own labels sit at its edge
            if na.split()[0] in ("ylabel", "xlabel", "title") and nb.startswith("axes"):
                continue
            assert not a.overlaps(b), f"{name}: {na} overlaps {nb}"


def _meaning(label: str) -> str:
    """What a legend label stands for: a peak marker is the height, a change marker is the ceiling."""
    head = label.split("\n")[0].split(" (")[0]
    if head.startswith("peak "):
        return "height"
    if " set at " in head:
        return "ceiling"
    return "height" if head.startswith("height") else head


def _colour_meanings(fig) -> dict[str, set[str]]:
    """colour (hex) -> what the labelled artists drawn in it stand for, over every panel of `fig`."""
    meanings: dict[str, set[str]] = {}
    for ax in fig.axes:
        for artist in [*ax.lines, *ax.patches]:
            color = artist.get_color() if hasattr(artist, "get_linestyle") and not hasattr(artist, "get_facecolor") \
                else artist.get_facecolor()
            key = mcolors.to_hex(color, keep_alpha=False)
            label = artist.get_label()
            meanings.setdefault(key, set())
            if label and not label.startswith("_"):
                meanings[key].add(_meaning(label))
    return meanings


def test_one_colour_means_one_thing_across_panels(figures) -> None:
    for name, fig in figures.items():
        meanings = _colour_meanings(fig)
        assert all(len(m) == 1 for m in meanings.values()), f"{name}: {meanings}"
    assert len(set(plot_flight.PALETTE.values())) == len(plot_flight.PALETTE)
    assert not set(plot_flight.MESSAGE_COLORS) & set(plot_flight.PALETTE.values())
