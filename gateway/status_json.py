"""The machine-readable status: one JSON document (schema `altguard-status/1`, docs/operator-guide.md),
built on the router thread, written to a file replaced atomically and published to readers on other threads.

`StatusPublisher.publish(now)` (a router timer) builds the document from a `gateway.status.StatusLine` view
of its own (`fork`: its rates are over the time since its previous document, whatever the status line on
stderr does) and the STATUSTEXTs the gateway sent (`Component.recent`), then
* writes it to `path` (if any) as `path.tmp` + `os.replace`: a reader sees the old file or the new one,
  never a part of one; a write error is logged once per kind and counted, the gateway goes on;
* publishes it as `latest`: one `Published` (the document as a dict, never changed after publication, and
  its JSON bytes), replaced by one assignment, so the HTTP thread (`gateway.http_status`) reads a
  consistent snapshot without touching anything the router thread owns.

Units: metres above home (positive up) for heights, seconds for ages, frames or bytes per second for
rates, Unix seconds for `time_unix` and the texts' `t_unix`.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from pathlib import Path
from typing import TYPE_CHECKING, Callable, NamedTuple, Sequence

from gateway import __version__
from gateway.component import SentText, severity_name
from gateway.mavlink.links import Link
from gateway.status import StatusLine

if TYPE_CHECKING:
    from gateway.app import Gateway

SCHEMA = "altguard-status/1"
STATUS_FILE = "status.json"      # its name in $RUNTIME_DIRECTORY
RECENT_IN_DOCUMENT = 10          # the last STATUSTEXTs in `interventions`
log = logging.getLogger("gateway.status_json")


class Published(NamedTuple):
    """A status document as published: `doc` (never mutated after publication) and its UTF-8 JSON."""

    doc: dict
    body: bytes


class StatusPublisher:
    """Builds, writes and publishes the status document (see the module docstring).

    view: a StatusLine fork for this publisher alone. recent: the STATUSTEXTs sent (Component.recent).
    relaxed: the relaxed parameters now (ParamServer.relaxed). settings: fixed facts for the document
    (`ceiling_m` and the like come from the view; these are e.g. signing, semantics). path: the status file,
    or None.
    """

    def __init__(self, view: StatusLine, recent: Sequence[SentText], relaxed: Callable[[], Sequence[str]],
                 settings: Callable[[], dict], path: Path | None, started_unix: float | None = None) -> None:
        self.view = view
        self.recent = recent
        self.relaxed = relaxed
        self.settings = settings
        self.path = path
        self.started_unix = time.time() if started_unix is None else started_unix
        self.latest: Published | None = None
        self.write_errors = 0
        self._last_error: str | None = None

    def publish(self, now: float) -> Published:
        """Build the document at `now` (monotonic s), write the file, publish it; return it."""
        doc = self.document(now)
        body = json.dumps(doc, separators=(",", ":"), allow_nan=False).encode()
        if self.path is not None:
            self._write(body)
        self.latest = Published(doc, body)
        return self.latest

    def _write(self, body: bytes) -> None:
        tmp = self.path.with_name(self.path.name + ".tmp")          # type: ignore[union-attr]
        try:
            with open(tmp, "wb") as f:
                f.write(body)
            os.replace(tmp, self.path)                              # type: ignore[arg-type]
            self._last_error = None
        except OSError as e:
            self.write_errors += 1
            reason = e.strerror or str(e)
            if reason != self._last_error:
                log.warning("status file %s: %s", self.path, reason)
                self._last_error = reason

    def document(self, now: float) -> dict:
        """The status document (schema `altguard-status/1`, docs/operator-guide.md)."""
        v = self.view
        v.turn(now)
        st = v.state
        z = st.z_home
        ceiling, boundary = v.limits() if v.limits is not None else (None, None)
        k = v.thrust_report.counters
        seen = st.sysid is not None
        age = now - min(st.position_t, st.attitude_t) if seen else None
        return {
            "schema": SCHEMA,
            "version": __version__,
            "time_unix": round(time.time(), 3),
            "uptime_s": round(time.time() - self.started_unix, 3),
            "height_m": None if z is None else round(-z, 3),
            "ceiling_m": ceiling,
            "boundary_m": boundary,
            "vehicle": {
                "seen": seen,
                "sysid": st.sysid,
                "armed": bool(st.armed) if seen else None,
                "offboard": bool(st.external_control) if seen else None,
                "state_age_s": round(age, 3) if age is not None and math.isfinite(age) else None,
                "fresh": st.fresh(now) if seen else False,
            },
            "filter": {
                "enabled": v.filter_enabled(),
                "activity": v.activity,
                "decisions": k.decisions,
                "limited": k.interventions,
                "fallbacks": k.fallbacks,
                "infeasible": k.infeasible,
                "invalid": k.rejected_invalid,
                "resent": v.runner.held.sent,
            },
            "monitor_only": v.monitor_only(),
            "relaxed": list(self.relaxed()),
            "alarms": v.alarms(now),
            "links": [_link(link, v.rates.get(link.name, (0.0,) * 4), now) for link in v.links],
            "router": {"guard_errors": v.router.guard_errors, "guard_drops": v.router.guard_drops,
                       "unroutable": v.router.unroutable},
            "hover": {"thrust": round(v.hover.value, 4), "source": v.hover.source},
            "interventions": [{"t_unix": round(t.t_unix, 3), "severity": severity_name(t.severity),
                               "text": t.text} for t in list(self.recent)[-RECENT_IN_DOCUMENT:]][::-1],
            "settings": self.settings(),
            "details": [part() for part in v.extra],
        }


def _link(link: Link, rates: tuple[float, ...], now: float) -> dict:
    """One link's entry: name, URL, kind, peers, the age of the last frame from a peer, rates, counters."""
    c = link.counters
    last = max((p.last_rx for p in link.peers), default=None)
    return {
        "name": link.name,
        "url": link.spec.url,
        "kind": link.spec.kind,
        "peers": link.peer_count,
        "last_rx_age_s": None if last is None else round(max(now - last, 0.0), 3),
        "frames_in_per_s": round(rates[0], 1),
        "frames_out_per_s": round(rates[1], 1),
        "bytes_in_per_s": round(rates[2], 1),
        "bytes_out_per_s": round(rates[3], 1),
        "frames_in": c.frames_in,
        "frames_out": c.frames_out,
        "malformed": c.malformed,
        "lost": c.dropped - c.no_peer,
        "no_peer": c.no_peer,
    }


def status_file_path(option: str | None, environ: dict[str, str] | None = None) -> Path | None:
    """The status file: `--status-file PATH` ('none': no file), else STATUS_FILE in systemd's
    $RUNTIME_DIRECTORY (its first directory), else None."""
    if option is not None:
        return None if option.lower() == "none" else Path(option)
    runtime = (os.environ if environ is None else environ).get("RUNTIME_DIRECTORY", "")
    first = runtime.split(":")[0]
    return Path(first) / STATUS_FILE if first else None


def status_publisher(gateway: "Gateway", path: Path | None) -> StatusPublisher:
    """The publisher of `gateway`'s status (its own view of the status line's parts), writing to `path`."""
    def settings() -> dict:
        g = gateway.config.gateway
        return {"thrust_semantics": gateway.guard.semantics, "fallback": g.fallback,
                "signing": gateway.signing.status(), "status_file": None if path is None else str(path)}
    return StatusPublisher(gateway.status.fork(gateway.clock()), gateway.component.recent,
                           lambda: gateway.params.relaxed, settings, path)
