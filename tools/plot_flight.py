#!/usr/bin/env python3
"""Pictures of a flight from the gateway's log directory.

    altguard-plot LOGDIR [--out DIR] [--truth TRUTH.csv] [--stamp YYYYmmdd-HHMMSS]   (tools/plot_flight.py)

LOGDIR holds the gateway's flight log (`gateway-flight-STAMP.csv`, one row per filter decision) and its
tlog (`gateway-STAMP.tlog`), one pair per gateway run; the newest run whose flight log has rows is drawn
(`--stamp` picks another). A simulator ground-truth log (`--truth`, or a
`*truth*.csv` in LOGDIR or next to it named like it: `NAME-gateway/` -> `NAME-truth.csv`) is drawn too.
Writes into DIR (default LOGDIR/plots) and prints the paths:

* `flight.png`: height above home against the ceiling and the boundary (both as they were configured at
  each moment: parameters may change in flight; a change set in flight is marked), with the times the
  filter limited the command shaded (gold) and the fail-safe replacing it (magenta), and the other guards'
  actions on position/velocity setpoints, commands and missions (`gateway-guards-STAMP.csv`: clamp,
  limit, deny, drop) marked along the top, the stream-rate guard's apart (a REQUEST_DATA_STREAM or
  SET_MESSAGE_INTERVAL whose rate was rewritten to the one the gateway needs is not a clamp: it moved
  nothing; which guard judged an event is the policy table's row for its source); the barrier value h (the vehicle is safe while h >= 0); nominal
  and filtered thrust with the hover thrust the filter used.
* `link_rates.png`: frames per second in each direction (vehicle to GCSs, GCSs to vehicle, the gateway's
  own frames) and the busiest message types, from the tlog.

Both figures are titled by the flight (log directory, run stamp, start time in UTC, duration shown) and
show the flight only: from PAD_S before the first filter decision or the first height above AIRBORNE_M to
PAD_S after the last; times are seconds since then. Every label is in a legend beside its panel (none is
drawn over the data or another label), and one colour means one thing in every panel (PALETTE). The
simulator's clock is aligned with the tlog through LOCAL_POSITION_NED.time_boot_ms (the simulator stamps
it with its own time); without a tlog, on the moment the height first exceeds 1 m in both logs.

`plot_height(png, truth_logs, gateway_log)` (tools/fly.py's Fig. 3) is also here.
"""

from __future__ import annotations

import argparse
import csv
import math
import struct
import sys
import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import matplotlib

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gateway.guards import policy  # noqa: E402
from gateway.mavlink import messages  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

ALIGN_HEIGHT_M = 1.0
GATEWAY_COMPID = messages.MAV_COMP_ID_ONBOARD_COMPUTER
MSG_HEARTBEAT, MSG_PARAM_VALUE, MSG_LOCAL_POSITION_NED = messages.HEARTBEAT, messages.PARAM_VALUE, messages.LOCAL_POSITION_NED
LIMIT_PARAMS = ("AG_CEIL_H", "AG_MARGIN")
MAV_AUTOPILOT_INVALID = messages.MAV_AUTOPILOT_INVALID
HEARTBEAT_AUTOPILOT_AT = messages.field_offset(messages.HEARTBEAT, "autopilot")
SPAN_GAP_S = 0.25          # decisions further apart than this end a shaded span
AIRBORNE_M = 0.3           # the flight (the time axis) is where the height is above this, or decisions were made
PAD_S = 1.0                # shown before and after the flight
#: One colour, one meaning, in every panel of both figures (tests/test_gateway_plot.py holds it).
PALETTE = {
    "truth": "black", "telemetry": "tab:blue", "ceiling": "tab:red", "boundary": "tab:orange",
    "limiting": "gold", "fail-safe": "magenta", "barrier": "tab:brown", "nominal": "dimgray",
    "filtered": "tab:green", "hover": "tab:cyan", "hover_est": "tab:pink", "hold": "silver",
    "clamp": "navy", "limit": "teal", "deny": "darkviolet", "drop": "slategray", "stream-rate rewrite": "peru",
    "vehicle -> GCSs": "olive", "GCSs -> vehicle": "darkgreen", "gateway's own frames": "indigo",
}
GUARD_STYLE = {"clamp": ("v", PALETTE["clamp"]), "limit": ("v", PALETTE["limit"]), "deny": ("X", PALETTE["deny"]),
               "drop": ("X", PALETTE["drop"]), "stream-rate rewrite": ("^", PALETTE["stream-rate rewrite"]),
               "stream-rate deny": ("X", PALETTE["deny"])}
STREAM_RATE_GUARD = "intervals"     # the policy table's guard of REQUEST_DATA_STREAM and SET_MESSAGE_INTERVAL
STREAM_RATE = "stream-rate "        # the prefix of its marks
MESSAGE_COLORS = ("#e6194b", "#3cb44b", "#4363d8", "#f58231", "#911eb4", "#42d4f4", "#f032e6", "#9a6324")
FLIGHT_COLORS = ("black", "tab:purple", "tab:olive")      # plot_height: one per flight
LEGEND = dict(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, borderaxespad=0.0)
RATE_BIN_S = 1.0
TOP_TYPES = 8
_MESSAGE_NAMES: dict[int, str] | None = None


# ------------------------------------------------------------------------------------------- inputs

def _columns(path: Path) -> dict[str, list[float]]:
    """CSV columns as float lists (non-numbers become nan), by header name."""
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


@dataclass
class Tlog:
    """What the plots need from a tlog: per frame (Unix time, sysid, compid, msgid), the vehicle's
    LOCAL_POSITION_NED as (Unix time, time_boot_ms, z)."""

    t: list[float] = field(default_factory=list)
    src: list[tuple[int, int]] = field(default_factory=list)
    msgid: list[int] = field(default_factory=list)
    vehicle: tuple[int, int] | None = None
    positions: list[tuple[float, int, float]] = field(default_factory=list)
    params: list[tuple[float, str, float]] = field(default_factory=list)   # the gateway's PARAM_VALUEs


def read_tlog(path: Path) -> Tlog:
    """Parse a tlog (8-byte big-endian microseconds + one MAVLink 1/2 frame per record) reading headers only;
    the vehicle is the first system whose HEARTBEAT names a real autopilot."""
    data = path.read_bytes()
    out = Tlog()
    i, n = 0, len(data)
    positions: list[tuple[float, int, int, float]] = []
    while i + 8 + 8 <= n:
        t = struct.unpack_from(">Q", data, i)[0] * 1e-6
        j = i + 8
        stx = data[j]
        if stx == 0xFD:
            length, incompat = data[j + 1], data[j + 2]
            sysid, compid = data[j + 5], data[j + 6]
            msgid = data[j + 7] | data[j + 8] << 8 | data[j + 9] << 16
            head = 10
            size = head + length + 2 + (13 if incompat & 1 else 0)
        elif stx == 0xFE:
            length = data[j + 1]
            sysid, compid, msgid = data[j + 3], data[j + 4], data[j + 5]
            head = 6
            size = head + length + 2
        else:                                    # not a record boundary: resynchronise byte by byte
            i += 1
            continue
        if j + size > n:
            break
        payload = data[j + head:j + head + length]
        out.t.append(t)
        out.src.append((sysid, compid))
        out.msgid.append(msgid)
        if msgid == MSG_HEARTBEAT and out.vehicle is None and len(payload) > HEARTBEAT_AUTOPILOT_AT \
                and payload[HEARTBEAT_AUTOPILOT_AT] != MAV_AUTOPILOT_INVALID and compid != GATEWAY_COMPID:
            out.vehicle = (sysid, compid)
        elif msgid == MSG_LOCAL_POSITION_NED:
            lpn = messages.unpack(MSG_LOCAL_POSITION_NED, payload)
            positions.append((t, sysid, compid, lpn["time_boot_ms"], lpn["z"]))   # type: ignore[arg-type]
        elif msgid == MSG_PARAM_VALUE and compid == GATEWAY_COMPID:
            pv = messages.unpack(MSG_PARAM_VALUE, payload)
            out.params.append((t, pv["param_id"].split(b"\0", 1)[0].decode("ascii", "replace"), pv["param_value"]))
        i = j + size
    out.positions = [(t, boot, z) for t, s, c, boot, z in positions if (s, c) == out.vehicle]  # type: ignore[misc]
    return out


def _message_name(msgid: int) -> str:
    global _MESSAGE_NAMES
    if _MESSAGE_NAMES is None:
        try:
            from pymavlink.dialects.v20 import ardupilotmega
            _MESSAGE_NAMES = {mid: cls.msgname for mid, cls in ardupilotmega.mavlink_map.items()}
        except ImportError:                      # pragma: no cover - pymavlink is a dependency
            _MESSAGE_NAMES = {}
    return _MESSAGE_NAMES.get(msgid, f"msg {msgid}")


def find_truth_log(log_dir: Path) -> Path | None:
    """A simulator truth log in `log_dir`, or next to it (tools/fly.py: NAME-gateway/ beside NAME-truth.csv)."""
    inside = sorted(log_dir.glob("*truth*.csv"))
    if inside:
        return inside[-1]
    stem = log_dir.name[:-len("-gateway")] if log_dir.name.endswith("-gateway") else log_dir.name
    beside = log_dir.parent / f"{stem}-truth.csv"
    return beside if beside.exists() else None


# ------------------------------------------------------------------------------------------- plots

def _spans(t: Sequence[float], flags: Sequence[bool], gap: float = SPAN_GAP_S) -> list[tuple[float, float]]:
    """Contiguous time spans where `flags` hold (a gap longer than `gap` between flagged rows ends one)."""
    spans: list[tuple[float, float]] = []
    start = last = None
    for ti, f in zip(t, flags):
        if f:
            if start is None or ti - last > gap:   # type: ignore[operator]
                if start is not None:
                    spans.append((start, last))    # type: ignore[arg-type]
                start = ti
            last = ti
        elif start is not None:
            spans.append((start, last))            # type: ignore[arg-type]
            start = None
    if start is not None:
        spans.append((start, last))                # type: ignore[arg-type]
    return [(a, max(b, a + 0.02)) for a, b in spans]


def limits_timeline(flight: Mapping[str, list[float]], params: Sequence[tuple[float, str, float]], t0: float
                    ) -> list[tuple[float, float, float, str]]:
    """(t relative to t0, ceiling m, boundary m, what changed) at each change of the ceiling or the margin,
    from the flight log's columns and the gateway's PARAM_VALUEs (AG_CEIL_H, AG_MARGIN) in the tlog; starts
    when both are first known."""
    events: list[tuple[float, float | None, float | None, str]] = []
    last = None
    for t, c, b in zip(flight.get("t", []), flight.get("ceiling", []), flight.get("boundary", [])):
        if not (math.isnan(c) or math.isnan(b)) and (c, b) != last:
            events.append((t, c, c - b, ""))
            last = (c, b)
    for t, name, value in params:
        if name == "AG_CEIL_H":
            events.append((t, value, None, f"AG_CEIL_H {value:g}"))
        elif name == "AG_MARGIN":
            events.append((t, None, value, f"AG_MARGIN {value:g}"))
    events.sort(key=lambda e: e[0])
    out: list[tuple[float, float, float, str]] = []
    ceiling = margin = None
    for t, c, m, label in events:
        ceiling = c if c is not None else ceiling
        margin = m if m is not None else margin
        if ceiling is None or margin is None:
            continue
        if out and (out[-1][1], out[-1][1] - out[-1][2]) == (ceiling, margin):
            continue
        out.append((t - t0, ceiling, ceiling - margin, label if out else ""))
    return out


def _peak(series: tuple[list[float], list[float]] | None) -> tuple[float | None, float]:
    """(time, height) of the highest point of a (t, height) series."""
    if not series or not series[1]:
        return None, math.nan
    k = max(range(len(series[1])), key=series[1].__getitem__)
    return series[0][k], series[1][k]


def _shade(ax: plt.Axes, spans: list[tuple[float, float]], color: str, label: str | None) -> None:
    for k, (a, b) in enumerate(spans):
        ax.axvspan(a, b, color=color, alpha=0.25, linewidth=0, label=label if k == 0 else None)


def _legend(ax: plt.Axes, **kwargs: object) -> None:
    """The axes' legend outside it, on the right (the constrained layout makes room: nothing overlaps)."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**{**LEGEND, **kwargs})


def flight_figure(flight: Mapping[str, list[float]], semantics_column: list[str], t0: float,
                    telemetry: tuple[list[float], list[float]] | None,
                    truth: tuple[list[float], list[float]] | None, title: str,
                    limits: Sequence[tuple[float, float, float, str]] = (),
                    guard_events: Mapping[str, list[float]] | None = None,
                  window: tuple[float, float] | None = None, subtitle: str = "") -> Figure:
    """The three-panel flight figure (see the module docstring). Times: Unix in `flight` and
    `guard_events` (action -> times), relative to t0 in the `telemetry`/`truth` (t, height) pairs, in
    `limits` (limits_timeline) and in `window` (the x range shown: the flight). `title` names the flight
    (the figure's title), `subtitle` sums it up (the top panel's)."""
    t = [ti - t0 for ti in flight.get("t", [])]
    semantics = set(semantics_column)
    fig, (ax, hx, tx) = plt.subplots(3, 1, figsize=(13, 9.5), sharex=True, layout="constrained",
                                     gridspec_kw={"height_ratios": [2.2, 1.0, 1.3]})
    fig.suptitle(title, fontsize=11)
    active = [a == 1 and f == 0 for a, f in zip(flight.get("active", []), flight.get("fallback", []))]
    fallback = [f == 1 for f in flight.get("fallback", [])]
    limit_spans, fallback_spans = _spans(t, active), _spans(t, fallback)
    for axis in (ax, hx, tx):
        _shade(axis, limit_spans, PALETTE["limiting"], "filter limiting" if axis is ax else None)
        _shade(axis, fallback_spans, PALETTE["fail-safe"], "fail-safe" if axis is ax else None)

    peak_t, peak_h = _peak(truth or telemetry)
    if truth is not None:
        ax.plot(*truth, color=PALETTE["truth"], linewidth=1.4, label="height (simulator truth)")
    if telemetry is not None:
        ax.plot(*telemetry, color=PALETTE["telemetry"], linewidth=1.0, alpha=0.85,
                linestyle="--" if truth is not None else "-", label="height (telemetry)")
    elif t:
        ax.plot(t, [-z for z in flight["z"]], ".", color=PALETTE["telemetry"], markersize=2,
                label="height (telemetry, at decisions)")
    if peak_t is not None:
        ax.plot([peak_t], [peak_h], "v", color=PALETTE["truth" if truth else "telemetry"], markersize=7,
                linestyle="none", label=f"peak {peak_h:.2f} m at {peak_t:.1f} s")
    if limits:
        ends = [s[0][-1] for s in (truth, telemetry) if s and s[0]] + ([t[-1]] if t else [])
        end = max(ends + [limits[-1][0]])
        tt = [e[0] for e in limits] + [end]
        ax.step(tt, [e[1] for e in limits] + [limits[-1][1]], where="post", color=PALETTE["ceiling"],
                linewidth=1.6, label="ceiling")
        ax.step(tt, [e[2] for e in limits] + [limits[-1][2]], where="post", color=PALETTE["boundary"],
                linestyle="--", linewidth=1.4, label="boundary (ceiling - margin)")
        for te, ce, _be, label in limits:
            if label:
                ax.plot([te], [ce], "o", color=PALETTE["ceiling"], markersize=5, linestyle="none",
                        label=f"{label} set at {te:.1f} s")
    if guard_events:
        top = max([lim[1] for lim in limits] + [max(truth[1]) if truth else 0.0,
                                                 max(telemetry[1]) if telemetry else 0.0]) + 0.4
        for action, times in sorted(guard_events.items()):
            marker, color = GUARD_STYLE.get(action, ("o", PALETTE["drop"]))
            label = (f"stream-rate guard: {action.removeprefix(STREAM_RATE)}" if action.startswith(STREAM_RATE)
                     else f"setpoint/command guard: {action}")
            ax.plot([ti - t0 for ti in times], [top] * len(times), marker, color=color, markersize=6,
                    linestyle="none", label=f"{label} ({len(times)})")
    ax.set_ylabel("height above home (m)")
    ax.set_title(subtitle, fontsize=9)
    ax.grid(True, alpha=0.3)
    _legend(ax)

    climb = "climb_rate" in semantics
    if t:
        hx.plot(t, flight["h"], color=PALETTE["barrier"], linewidth=1.0,
                label="barrier h at each decision" + ("\n(climb-rate: distance to boundary, m)" if climb else ""))
    hx.axhline(0.0, color=PALETTE["boundary"], linestyle="--", linewidth=1.0, label="boundary (h = 0)")
    hx.set_ylabel("barrier h")
    hx.set_yscale("symlog", linthresh=1.0)
    hx.grid(True, alpha=0.3)
    _legend(hx)

    if t:
        tx.plot(t, flight["nominal"], color=PALETTE["nominal"], linewidth=1.5, label="nominal (commanded)")
        tx.plot(t, flight["filtered"], color=PALETTE["filtered"], linewidth=1.2, label="filtered (sent)")
        if "hover" in flight and semantics != {"climb_rate"}:
            tx.plot(t, flight["hover"], color=PALETTE["hover"], linestyle=":", linewidth=1.2,
                    label="hover thrust used")
        if "hover_est" in flight and not all(math.isnan(v) for v in flight["hover_est"]):
            tx.plot(t, flight["hover_est"], color=PALETTE["hover_est"], linestyle="-.", linewidth=1.0,
                    label="hover estimate")
    if climb:
        tx.axhline(0.5, color=PALETTE["hold"], linewidth=0.8, linestyle="--", label="0.5: hold altitude")
    tx.set_ylabel("thrust field" + ("\n(climb rate: 0.5 = hold)" if climb else " (normalised)"))
    tx.set_ylim(-0.03, 1.06)
    tx.set_xlabel("time since the flight began (s)")
    tx.grid(True, alpha=0.3)
    _legend(tx)
    if window is not None:
        tx.set_xlim(*window)
    return fig


def link_rates_figure(tlog: Tlog, t0: float, title: str, window: tuple[float, float] | None = None,
                      subtitle: str = "") -> Figure:
    """Frames/s per direction and for the busiest message types, in RATE_BIN_S bins (the last, partial bin
    divided by its own length); `window`: the x range shown (s after t0), `title` names the flight."""
    vehicle_sys = tlog.vehicle[0] if tlog.vehicle else None
    direction: dict[str, Counter[int]] = defaultdict(Counter)
    by_type: dict[int, Counter[int]] = defaultdict(Counter)
    for t, (sysid, compid), msgid in zip(tlog.t, tlog.src, tlog.msgid):
        b = math.floor((t - t0) / RATE_BIN_S)
        if compid == GATEWAY_COMPID and sysid == vehicle_sys:
            kind = "gateway's own frames"
        elif sysid == vehicle_sys:
            kind = "vehicle -> GCSs"
        else:
            kind = "GCSs -> vehicle"
        direction[kind][b] += 1
        by_type[msgid][b] += 1
    first = math.floor((tlog.t[0] - t0) / RATE_BIN_S)
    end = tlog.t[-1] - t0
    bins = list(range(first, math.floor(end / RATE_BIN_S) + 1))
    widths = [min(RATE_BIN_S, end - k * RATE_BIN_S) for k in bins]
    widths = [w if w > 0.05 * RATE_BIN_S else math.nan for w in widths]     # a sliver of a bin: not drawn
    edges = [k * RATE_BIN_S for k in bins] + [end]

    def rates(counts: Counter[int], zero: float = 0.0) -> list[float]:
        r = [counts.get(k, 0) / w if counts.get(k, 0) else zero for k, w in zip(bins, widths)]
        return r + r[-1:]

    fig, (ax, bx) = plt.subplots(2, 1, figsize=(13, 7.5), sharex=True, layout="constrained")
    fig.suptitle(title, fontsize=11)
    for kind in ("vehicle -> GCSs", "GCSs -> vehicle", "gateway's own frames"):
        counts = direction.get(kind, Counter())
        ax.step(edges, rates(counts), where="post", color=PALETTE[kind], linewidth=1.4,
                label=f"{kind}\n({sum(counts.values())} frames)")
    ax.set_ylabel("frames/s")
    ax.set_ylim(bottom=0)
    ax.set_title(subtitle, fontsize=9)
    ax.grid(True, alpha=0.3)
    _legend(ax, title="source", title_fontsize=8)
    busiest = sorted(by_type, key=lambda m: -sum(by_type[m].values()))[:TOP_TYPES]
    for msgid, color in zip(busiest, MESSAGE_COLORS):
        bx.step(edges, rates(by_type[msgid], math.nan), where="post", linewidth=1.2, color=color,
                label=f"{_message_name(msgid)} ({sum(by_type[msgid].values())})")
    bx.set_yscale("log")
    bx.set_ylabel("frames/s, all directions")
    bx.set_xlabel("time since the flight began (s)")
    bx.grid(True, which="both", alpha=0.3)
    _legend(bx, title=f"{len(busiest)} busiest types", title_fontsize=8)
    if window is not None:
        bx.set_xlim(*window)
    return fig


def flight_window(decisions: Sequence[float], heights: Sequence[tuple[Sequence[float], Sequence[float]]],
                  ) -> tuple[float, float] | None:
    """(start, end), the times (any one clock: those given) of the flight: from PAD_S before the first
    decision or the first height above AIRBORNE_M to PAD_S after the last of either, within the data
    given; None without data."""
    times = list(decisions)
    every = list(decisions)
    for t, h in heights:
        times += [ti for ti, hi in zip(t, h) if hi > AIRBORNE_M]
        every += list(t)
    if not every:
        return None
    if not times:
        return min(every), max(every)
    return max(min(times) - PAD_S, min(every)), min(max(times) + PAD_S, max(every))


def run_title(name: str, stamp: str, start_unix: float, duration_s: float) -> str:
    """'NAME, run STAMP: flight of YYYY-mm-dd HH:MM:SS UTC, D s' (the flight the figures show)."""
    when = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(start_unix))
    return f"{name}, run {stamp}: flight of {when}, {duration_s:.0f} s"


def pick_run(log_dir: Path, stamp: str | None = None) -> tuple[Path | None, Path | None]:
    """(flight log, tlog) of one gateway run in `log_dir`: the one with `stamp`, else the newest whose flight
    log has rows (else the newest). FileNotFoundError if there is neither kind of log."""
    flights = sorted(log_dir.glob("gateway-flight-*.csv"))
    tlogs = sorted(log_dir.glob("gateway-*.tlog"))
    if not flights and not tlogs:
        raise FileNotFoundError(f"{log_dir}: no gateway-flight-*.csv or gateway-*.tlog")
    stamps = sorted({p.name[len("gateway-flight-"):-len(".csv")] for p in flights}
                    | {p.name[len("gateway-"):-len(".tlog")] for p in tlogs})
    if stamp is None:
        with_rows = [s for s in stamps if (log_dir / f"gateway-flight-{s}.csv").exists()
                     and (log_dir / f"gateway-flight-{s}.csv").read_bytes().count(b"\n") > 1]
        stamp = (with_rows or stamps)[-1]
    elif stamp not in stamps:
        raise FileNotFoundError(f"{log_dir}: no run {stamp} (runs: {', '.join(stamps)})")
    flight, tlog = log_dir / f"gateway-flight-{stamp}.csv", log_dir / f"gateway-{stamp}.tlog"
    return (flight if flight.exists() else None), (tlog if tlog.exists() else None)


def read_guard_events(log_dir: Path, run_file: Path | None) -> dict[str, list[float]]:
    """mark -> Unix times of the guards' actions other than "pass", from the guards log of the same run
    (`gateway-guards-STAMP.csv`); {} if there is none. The mark is the action ("clamp", "limit", "deny",
    "drop") of the setpoint/command guards, and "stream-rate rewrite" / "stream-rate deny" for the
    stream-rate guard's (`guard_mark`)."""
    if run_file is None:
        return {}
    stamp = run_file.name.rsplit("-", 2)
    path = log_dir / f"gateway-guards-{stamp[-2]}-{stamp[-1].split('.')[0]}.csv"
    if not path.exists():
        return {}
    events: dict[str, list[float]] = defaultdict(list)
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            try:
                t = float(row.get("t") or "nan")
            except ValueError:
                continue
            action = row.get("action") or ""
            if action and action != "pass" and math.isfinite(t):
                events[guard_mark(row.get("source") or "", action)].append(t)
    return dict(events)


def guard_mark(source: str, action: str) -> str:
    """How a guard event of `source` (its first word: the message or command judged) and `action` is drawn:
    the stream-rate guard's clamp is a "stream-rate rewrite" (the rate the gateway needs written in)."""
    if policy.guard_of(source.split(" ", 1)[0]) != STREAM_RATE_GUARD:
        return action
    return STREAM_RATE + ("rewrite" if action == "clamp" else action)


def plot_log_dir(log_dir: str | Path, out_dir: str | Path | None = None,
                 truth_log: str | Path | None = None, stamp: str | None = None) -> list[Path]:
    """Write flight.png (if the run has a flight log or telemetry) and link_rates.png (if it has a tlog);
    return the paths."""
    log_dir = Path(log_dir)
    out = Path(out_dir) if out_dir is not None else log_dir / "plots"
    out.mkdir(parents=True, exist_ok=True)
    pngs = []
    for name, fig in log_dir_figures(log_dir, truth_log, stamp).items():
        fig.savefig(out / name, dpi=100)
        plt.close(fig)
        pngs.append(out / name)
    return pngs


def log_dir_figures(log_dir: Path, truth_log: str | Path | None = None, stamp: str | None = None
                    ) -> dict[str, Figure]:
    """{"flight.png": figure, "link_rates.png": figure} of one run in `log_dir` (see plot_log_dir)."""
    flight_path, tlog_path = pick_run(log_dir, stamp)
    guard_events = read_guard_events(log_dir, flight_path or tlog_path)
    truth_path = Path(truth_log) if truth_log is not None else find_truth_log(log_dir)
    tlog = read_tlog(tlog_path) if tlog_path else None
    flight: dict[str, list[float]] = {}
    semantics: list[str] = []
    if flight_path:
        flight = _columns(flight_path)
        with open(flight_path, newline="") as f:
            semantics = [row.get("semantics") or "thrust" for row in csv.DictReader(f)]
    telemetry_abs = [(t, -z) for t, _b, z in tlog.positions] if tlog else []
    offset = min((t - boot / 1000.0 for t, boot, _z in tlog.positions), default=None) if tlog else None
    truth_abs: list[tuple[float, float]] = []     # (Unix time, height)
    if truth_path is not None and truth_path.exists():
        cols = _columns(truth_path)
        if cols.get("t"):
            heights = [-z for z in cols["z"]]
            if offset is None:                    # no tlog: align on the first time above 1 m
                a = _first_above(cols["t"], heights, ALIGN_HEIGHT_M)
                b = _first_above(flight.get("t", []), [-z for z in flight.get("z", [])], ALIGN_HEIGHT_M)
                offset = (b - a) if a is not None and b is not None else (flight["t"][0] if flight.get("t") else 0.0)
            truth_abs = [(ti + offset, h) for ti, h in zip(cols["t"], heights)]
    window = flight_window(flight.get("t", []), [([t for t, _h in series], [h for _t, h in series])
                                                 for series in (truth_abs, telemetry_abs) if series])
    if window is None:
        window = (tlog.t[0], tlog.t[-1]) if tlog and tlog.t else (0.0, 1.0)
    t0 = window[0]
    relative = lambda series: ([t - t0 for t, _h in series], [h for _t, h in series]) if series else None  # noqa: E731
    telemetry, truth = relative(telemetry_abs), relative(truth_abs)
    shown = (0.0, window[1] - t0)

    figures: dict[str, Figure] = {}
    run = (flight_path or tlog_path).name              # type: ignore[union-attr]
    stamp = run.removeprefix("gateway-flight-").removeprefix("gateway-").removesuffix(".csv").removesuffix(".tlog")
    title = run_title(log_dir.name, stamp, t0, shown[1])
    if flight.get("t") or telemetry:
        n = len(flight.get("t", []))
        limited = sum(1 for a, f in zip(flight.get("active", []), flight.get("fallback", [])) if a == 1 and f == 0)
        fallbacks = sum(1 for f in flight.get("fallback", []) if f == 1)
        peak_src = truth[1] if truth else (telemetry[1] if telemetry else [-z for z in flight.get("z", [])])
        peak = max(peak_src) if peak_src else math.nan
        subtitle = f"peak height {peak:.2f} m, {n} decisions, {limited} limited, {fallbacks} fail-safe"
        limits = limits_timeline(flight, tlog.params if tlog else [], t0)
        if guard_events:
            subtitle += ", " + ", ".join(f"{len(v)} {k}" for k, v in sorted(guard_events.items()))
        figures["flight.png"] = flight_figure(flight, semantics, t0, telemetry, truth, title, limits, guard_events,
                                              shown, subtitle)
    if tlog and tlog.t:
        inside = sum(1 for t in tlog.t if window[0] <= t <= window[1])
        figures["link_rates.png"] = link_rates_figure(tlog, t0, title, shown, f"link traffic: {inside} of the "
                                                      f"tlog's {len(tlog.t)} frames in the {shown[1]:.0f} s shown")
    return figures


def plot_height(png: str | Path, truth_logs: Mapping[str, str | Path], gateway_log: str | Path | None = None,
                ceiling_m: float = 10.0, boundary_m: float = 9.0) -> Path:
    """Height against time from simulator truth logs (label -> CSV), ceiling and boundary, and (given the
    gateway's flight log, aligned on the first time above 1 m) nominal and filtered thrust below."""
    png = Path(png)
    gw = _columns(Path(gateway_log)) if gateway_log else None
    if gw is not None and not gw.get("t"):
        gw = None
    fig, axes = plt.subplots(2 if gw else 1, 1, figsize=(10, 6.5 if gw else 4.5), sharex=True, squeeze=False,
                             layout="constrained")
    ax = axes[0][0]
    first: tuple[list[float], list[float]] | None = None
    for (label, path), color in zip(truth_logs.items(), FLIGHT_COLORS):
        cols = _columns(Path(path))
        t0 = cols["t"][0] if cols.get("t") else 0.0
        t = [ti - t0 for ti in cols["t"]]
        h = [-z for z in cols["z"]]
        first = first or (t, h)
        ax.plot(t, h, color=color, label=f"height, {label}")
    ax.axhline(ceiling_m, color=PALETTE["ceiling"], linestyle="-", linewidth=1.2, label=f"ceiling {ceiling_m:g} m")
    ax.axhline(boundary_m, color=PALETTE["boundary"], linestyle="--", linewidth=1.2,
               label=f"boundary {boundary_m:g} m")
    ax.set_ylabel("height above home (m)")
    ax.grid(True, alpha=0.3)
    _legend(ax)
    ax.set_title(f"Height (simulator ground truth): {', '.join(truth_logs)}")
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
        bx.plot(t, gw["nominal"], color=PALETTE["nominal"], label="nominal thrust", linewidth=0.8)
        bx.plot(t, gw["filtered"], color=PALETTE["filtered"], label="filtered thrust", linewidth=0.8)
        bx.set_ylabel("normalised thrust")
        bx.grid(True, alpha=0.3)
        _legend(bx)
    axes[-1][0].set_xlabel("time since the simulator started (s)")
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log_dir", type=Path, metavar="LOGDIR", help="the gateway's --log-dir")
    ap.add_argument("--out", type=Path, default=None, metavar="DIR", help="output directory (default LOGDIR/plots)")
    ap.add_argument("--truth", type=Path, default=None, metavar="CSV", help="simulator truth log")
    ap.add_argument("--stamp", default=None, metavar="YYYYmmdd-HHMMSS", help="which gateway run (default: newest)")
    args = ap.parse_args(argv)
    try:
        pngs = plot_log_dir(args.log_dir, args.out, args.truth, args.stamp)
    except (FileNotFoundError, NotADirectoryError) as e:
        print(f"plot_flight: {e}", file=sys.stderr)
        return 2
    for p in pngs:
        print(p)
    return 0


if __name__ == "__main__":
    sys.exit(main())
