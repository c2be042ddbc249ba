"""`gateway --http HOST:PORT`: the status over HTTP, from a thread that only reads published snapshots.

    /status.json   the status document (`gateway.status_json`, schema altguard-status/1)
    /metrics       the same facts in Prometheus text format (prometheus_client, the `http` extra)
    /              a small live page (gateway/data/status.html) that fetches /status.json every second

The server runs in a daemon thread of its own (`http.server.ThreadingHTTPServer`). Its only input is
`latest()`, which returns the last `Published` snapshot (or None before the first): the router thread
builds and publishes it, this thread never touches router, link or gateway state. Requests are GET only;
nothing can be changed over HTTP. Off by default; a bare PORT binds loopback (127.0.0.1), and any other
address is the operator's choice (the page shows the vehicle's state to whoever reaches it).

prometheus_client is imported when the server is made: `StatusServer` raises `MissingExtra` (naming the
extra to install) without it, and the gateway runs without the extra as long as --http is not given.
"""

from __future__ import annotations

import socket
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Callable, Iterator

from gateway.status_json import Published

PAGE = resources.files("gateway") / "data" / "status.html"
EXTRA = "http"
DEFAULT_HOST = "127.0.0.1"


class MissingExtra(ImportError):
    """The `http` extra (prometheus_client) is not installed; str(e) is one line saying how to get it."""


def parse_address(text: str) -> tuple[str, int]:
    """`HOST:PORT`, `[V6]:PORT` or a bare `PORT` (loopback) as (host, port). Raises ValueError with the reason."""
    host, sep, port = text.strip().rpartition(":")
    if not sep:
        host = DEFAULT_HOST
    host = host.strip("[]")
    if not port.isdigit() or not 0 <= int(port) <= 65535 or (sep and not host):
        raise ValueError(f"--http {text!r}: expected PORT or HOST:PORT (PORT 0..65535)")
    return host, int(port)


class _Collector:
    """prometheus_client collector: the metric families of the latest snapshot (nothing before the first)."""

    def __init__(self, latest: Callable[[], Published | None]) -> None:
        self.latest = latest

    def collect(self) -> Iterator[object]:
        from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, InfoMetricFamily

        snap = self.latest()
        if snap is None:
            return
        d = snap.doc
        yield InfoMetricFamily("altguard", "the gateway's version", value={"version": d["version"]})
        gauges = (("altguard_height_meters", "height above home of the last position", d["height_m"]),
                  ("altguard_ceiling_meters", "ceiling in force, above home", d["ceiling_m"]),
                  ("altguard_boundary_meters", "boundary the filter keeps the vehicle under", d["boundary_m"]),
                  ("altguard_state_age_seconds", "age of the older of position and attitude",
                   d["vehicle"]["state_age_s"]),
                  ("altguard_state_fresh", "1 while the state is fresh enough to judge commands",
                   int(d["vehicle"]["fresh"])),
                  ("altguard_armed", "1 while the vehicle is armed", int(bool(d["vehicle"]["armed"]))),
                  ("altguard_filter_enabled", "1 while the altitude filter is enabled", int(d["filter"]["enabled"])),
                  ("altguard_monitor_only", "1 in monitor-only mode (nothing changed)", int(d["monitor_only"])),
                  ("altguard_relaxed_parameters", "parameters relaxed beyond the config file", len(d["relaxed"])),
                  ("altguard_alarms", "alarms now (see status.json alarms)", len(d["alarms"])),
                  ("altguard_uptime_seconds", "seconds since the gateway started", d["uptime_s"]))
        for name, doc, value in gauges:
            if value is not None:
                yield GaugeMetricFamily(name, doc, value=value)
        activity = GaugeMetricFamily("altguard_filter_activity", "what the filter did since the previous snapshot",
                                     labels=["activity"])
        for word in ("idle", "passing", "LIMITING", "FALLBACK"):
            activity.add_metric([word], int(d["filter"]["activity"] == word))
        yield activity
        f = d["filter"]
        for key, doc in (("decisions", "thrust commands judged"), ("limited", "thrust commands limited"),
                         ("fallbacks", "commands replaced by the fail-safe"),
                         ("infeasible", "decisions where the ceiling could not be held"),
                         ("invalid", "commands that could not be judged")):
            yield CounterMetricFamily(f"altguard_filter_{key}", doc, value=f[key])
        per_link = (("frames_in", "frames read", CounterMetricFamily),
                    ("frames_out", "frames sent", CounterMetricFamily),
                    ("malformed", "malformed stretches of input", CounterMetricFamily),
                    ("lost", "frames that should have gone out and did not", CounterMetricFamily),
                    ("peers", "current peers", GaugeMetricFamily))
        for key, doc, kind in per_link:
            family = kind(f"altguard_link_{key}", doc, labels=["link"])
            for link in d["links"]:
                family.add_metric([link["name"]], link[key])
            yield family


def require_extra() -> None:
    """Raise MissingExtra unless prometheus_client can be imported (to say so before any link opens)."""
    try:
        import prometheus_client  # noqa: F401
    except ImportError:
        raise MissingExtra(f"--http needs prometheus_client: pip install 'altguard[{EXTRA}]'") from None


class StatusServer:
    """The HTTP server on (host, port) (port 0: any free one; `address` is the bound one), serving
    `latest()` snapshots. `start()` runs it in a daemon thread, `close()` stops it."""

    def __init__(self, host: str, port: int, latest: Callable[[], Published | None]) -> None:
        require_extra()
        from prometheus_client import CollectorRegistry, generate_latest
        from prometheus_client.exposition import CONTENT_TYPE_LATEST

        registry = CollectorRegistry(auto_describe=False)
        registry.register(_Collector(latest))        # type: ignore[arg-type]
        page = PAGE.read_bytes()

        class Handler(BaseHTTPRequestHandler):
            server_version = "altguard"

            def do_GET(self) -> None:                 # noqa: N802 (http.server's name)
                path = self.path.split("?", 1)[0]
                if path == "/status.json":
                    snap = latest()
                    if snap is None:
                        self._send(503, "application/json", b'{"error":"no status yet"}')
                    else:
                        self._send(200, "application/json", snap.body)
                elif path == "/metrics":
                    self._send(200, CONTENT_TYPE_LATEST, generate_latest(registry))
                elif path in ("/", "/index.html"):
                    self._send(200, "text/html; charset=utf-8", page)
                else:
                    self._send(404, "text/plain", b"not found\n")

            def _send(self, code: int, ctype: str, body: bytes) -> None:
                self.send_response(code)
                self.send_header("Content-Type", ctype)
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Cache-Control", "no-store")
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, format: str, *args: object) -> None:   # noqa: A002 (the base's name)
                pass                                  # requests are not the journal's business

        self._server = _server_for(host)((host, port), Handler)
        self._server.daemon_threads = True
        self.address: tuple[str, int] = self._server.server_address[:2]     # type: ignore[assignment]
        self._thread = threading.Thread(target=self._server.serve_forever, name="altguard-http", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        if self._thread.is_alive():
            self._server.shutdown()
        self._server.server_close()


def _server_for(host: str) -> type[ThreadingHTTPServer]:
    """ThreadingHTTPServer for an IPv4 host, its AF_INET6 subclass for an IPv6 one."""
    if ":" not in host:
        return ThreadingHTTPServer
    return type("ThreadingHTTPServer6", (ThreadingHTTPServer,), {"address_family": socket.AF_INET6})
