"""The machine-readable status of a real gateway process (gateway.status_json, gateway.http_status): the
JSON status file (schema `altguard-status/1`: its keys and their types, the file replaced atomically: a
reader only ever sees a whole document), `--http 127.0.0.1:0` serving /status.json and /metrics (scraped
and parsed with prometheus_client's own text parser), and the live page rendered by a real headless
browser (Debian's chromium; .ci/run installs it when it is missing, so a missing chromium fails here
instead of skipping into green).

One gateway process (monitor-only, so it says "limits relaxed" in a STATUSTEXT: one intervention) with a
fake vehicle that reports 3.0 m above home and a fake GCS serves the whole module.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import threading
import urllib.request
from pathlib import Path
from typing import Iterator, NamedTuple

import pytest
from prometheus_client.parser import text_string_to_metric_families

from gateway_e2e import FakeEndpoint, connect, gateway_process
from support import ManagedProcess, wait_until

pytestmark = pytest.mark.io          # real sockets and gateway processes

HEIGHT_M = 3.0
BANNER_URL = re.compile(r"status page (http://127\.0\.0\.1:(\d+)/)")
NUMBER = (int, float)

# the document's keys and the types of their values (None: null allowed); nested dicts by their keys
SCHEMA: dict[str, object] = {
    "schema": str, "version": str, "time_unix": NUMBER, "uptime_s": NUMBER,
    "height_m": (*NUMBER, type(None)), "ceiling_m": NUMBER, "boundary_m": NUMBER,
    "vehicle": {"seen": bool, "sysid": (int, type(None)), "armed": (bool, type(None)),
                "offboard": (bool, type(None)), "state_age_s": (*NUMBER, type(None)), "fresh": bool},
    "filter": {"enabled": bool, "activity": str, "decisions": int, "limited": int, "fallbacks": int,
               "infeasible": int, "invalid": int, "resent": int},
    "monitor_only": bool, "relaxed": list, "alarms": list, "links": list,
    "router": {"guard_errors": int, "guard_drops": int, "unroutable": int},
    "hover": {"thrust": NUMBER, "source": str},
    "interventions": list, "settings": {"thrust_semantics": str, "fallback": str, "signing": str,
                                        "status_file": (str, type(None))},
    "details": list,
}
LINK_SCHEMA = {"name": str, "url": str, "kind": str, "peers": int, "last_rx_age_s": (*NUMBER, type(None)),
               "frames_in_per_s": NUMBER, "frames_out_per_s": NUMBER, "bytes_in_per_s": NUMBER,
               "bytes_out_per_s": NUMBER, "frames_in": int, "frames_out": int, "malformed": int, "lost": int,
               "no_peer": int}
TEXT_SCHEMA = {"t_unix": NUMBER, "severity": str, "text": str}


def check(doc: object, schema: dict, where: str = "") -> None:
    """`doc` has exactly `schema`'s keys, each value of its type(s) (bool is not taken for int)."""
    assert isinstance(doc, dict), where
    assert set(doc) == set(schema), f"{where}: keys {sorted(set(doc) ^ set(schema))} differ"
    for key, kind in schema.items():
        value = doc[key]
        if isinstance(kind, dict):
            check(value, kind, f"{where}.{key}")
            continue
        kinds = kind if isinstance(kind, tuple) else (kind,)
        assert isinstance(value, kinds) and not (isinstance(value, bool) and bool not in kinds), \
            f"{where}.{key} = {value!r}"


class Running(NamedTuple):
    proc: ManagedProcess
    url: str
    status_file: Path
    vehicle: FakeEndpoint


def fetch(url: str) -> tuple[str, bytes]:
    with urllib.request.urlopen(url, timeout=10) as r:        # noqa: S310 (a loopback URL of ours)
        return r.headers["Content-Type"], r.read()


@pytest.fixture(scope="module")
def gateway(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Running]:
    tmp = tmp_path_factory.mktemp("status")
    status_file = tmp / "run" / "status.json"
    status_file.parent.mkdir()
    stop = threading.Event()
    with gateway_process(tmp, extra=(
            "--param-file", "none", "--monitor-only", "--status-interval", "0", "--status-file", str(status_file),
            "--http", "127.0.0.1:0")) as (proc, vport, (gport,)), \
            FakeEndpoint(vport, 1, 1) as vehicle, FakeEndpoint(gport, 255, 190) as gcs:
        connect(vehicle, [gcs], proc)

        def telemetry() -> None:                 # the vehicle at HEIGHT_M, level, 20 Hz
            while not stop.wait(0.05):
                vehicle.send(vehicle.mav.local_position_ned_encode(0, 0, 0, -HEIGHT_M, 0, 0, 0))
                vehicle.send(vehicle.mav.attitude_encode(0, 0, 0, 0, 0, 0, 0))
                gcs.heartbeat()

        thread = threading.Thread(target=telemetry, daemon=True)
        thread.start()
        try:
            m = wait_until(lambda: BANNER_URL.search(proc.stderr_text()), 20, what="the banner's status page URL")
            yield Running(proc, m.group(1), status_file, vehicle)
        finally:
            stop.set()
            thread.join(5)
        assert proc.stop() == 0, proc.stderr_text()[-2000:]


def settled(doc: dict) -> bool:
    return doc.get("height_m") == HEIGHT_M and doc["vehicle"]["fresh"] and bool(doc["interventions"])


def read_status(path: Path) -> dict:
    return json.loads(path.read_bytes())


def test_the_status_file_follows_the_schema(gateway: Running) -> None:
    doc = wait_until(lambda: gateway.status_file.exists() and (d := read_status(gateway.status_file)) and
                     settled(d) and d, 20, interval=0.1, what="a status file with the vehicle at 3 m")
    check(doc, SCHEMA)
    assert doc["schema"] == "altguard-status/1"
    assert doc["ceiling_m"] > doc["boundary_m"] > HEIGHT_M
    assert doc["vehicle"]["seen"] and doc["vehicle"]["sysid"] == 1 and doc["vehicle"]["armed"] is True
    assert doc["monitor_only"] is True and doc["relaxed"] == ["AG_MONITOR"]
    assert doc["settings"]["status_file"] == str(gateway.status_file)
    assert [link["name"] for link in doc["links"]] == ["vehicle", "gcs"]
    for i, link in enumerate(doc["links"]):
        check(link, LINK_SCHEMA, f"links[{i}]")
        assert link["kind"] == "udpin" and link["peers"] == 1 and link["frames_in"] > 0
    for i, text in enumerate(doc["interventions"]):
        check(text, TEXT_SCHEMA, f"interventions[{i}]")
    assert any("relaxed" in t["text"] for t in doc["interventions"])
    assert all(isinstance(a, str) for a in doc["alarms"]) and all(isinstance(r, str) for r in doc["relaxed"])


def test_the_status_file_is_replaced_atomically(gateway: Running) -> None:
    """Every read of the file while it is rewritten is one whole document; each rewrite is a new inode
    (os.replace), never the old file truncated and written again."""
    path = gateway.status_file
    wait_until(path.exists, 20, what="the status file")
    inodes: set[int] = set()
    reads = 0

    def replaced_three_times() -> bool:
        nonlocal reads
        inodes.add(os.stat(path).st_ino)
        doc = read_status(path)                 # a torn file would raise here
        assert doc["schema"] == "altguard-status/1"
        reads += 1
        return len(inodes) >= 4
    wait_until(replaced_three_times, 30, interval=0.005, what="three rewrites of the status file")
    assert reads > len(inodes)
    assert not [p for p in path.parent.iterdir() if p.name not in (path.name, path.name + ".tmp")]


def test_status_json_over_http_is_the_same_document(gateway: Running) -> None:
    ctype, body = fetch(gateway.url + "status.json")
    assert ctype == "application/json"
    doc = json.loads(body)
    check(doc, SCHEMA)
    assert doc["version"] == read_status(gateway.status_file)["version"]
    ctype, page = fetch(gateway.url)
    assert ctype.startswith("text/html") and b"/status.json" in page
    with pytest.raises(urllib.error.HTTPError) as e:
        fetch(gateway.url + "nothing")
    assert e.value.code == 404


def test_metrics_are_scraped_and_parsed_by_prometheus_client(gateway: Running) -> None:
    def scrape() -> dict[str, list]:
        ctype, body = fetch(gateway.url + "metrics")
        assert ctype.startswith("text/plain; version=")      # the Prometheus text format
        return {f.name: f.samples for f in text_string_to_metric_families(body.decode())}
    families = wait_until(lambda: (f := scrape()).get("altguard_height_meters") and
                          f["altguard_height_meters"][0].value == HEIGHT_M and f, 20, interval=0.2,
                          what="the height in /metrics")
    value = {name: samples[0].value for name, samples in families.items() if len(samples) == 1}
    doc = read_status(gateway.status_file)
    assert value["altguard_ceiling_meters"] == doc["ceiling_m"]
    assert value["altguard_boundary_meters"] == doc["boundary_m"]
    assert value["altguard_monitor_only"] == 1 and value["altguard_relaxed_parameters"] == 1
    assert value["altguard_state_fresh"] == 1 and value["altguard_armed"] == 1
    assert families["altguard_info"][0].labels == {"version": doc["version"]}
    activity = {s.labels["activity"]: s.value for s in families["altguard_filter_activity"]}
    assert set(activity) == {"idle", "passing", "LIMITING", "FALLBACK"} and sum(activity.values()) == 1
    frames_in = {s.labels["link"]: s.value for s in families["altguard_link_frames_in"] if s.name.endswith("_total")}
    assert set(frames_in) == {"vehicle", "gcs"} and min(frames_in.values()) > 0
    for counter in ("altguard_filter_decisions", "altguard_filter_limited", "altguard_filter_fallbacks"):
        assert families[counter][0].name == counter + "_total"
    peers = {s.labels["link"]: s.value for s in families["altguard_link_peers"]}
    assert peers == {"vehicle": 1, "gcs": 1}


def chromium() -> str:
    exe = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    assert exe is not None, "no chromium: apt-get install chromium (.ci/run installs it)"
    return exe


def test_the_live_page_renders_the_status_in_a_headless_browser(gateway: Running, tmp_path: Path) -> None:
    """chromium loads the page, whose script fetches /status.json and fills it in; --dump-dom prints the
    document as the script left it (virtual time: its timers run, so it has refreshed more than once)."""
    wait_until(lambda: settled(json.loads(fetch(gateway.url + "status.json")[1])), 20, interval=0.1,
               what="the vehicle at 3 m in /status.json")
    r = subprocess.run([chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                        "--no-first-run", "--disable-extensions", f"--user-data-dir={tmp_path / 'profile'}",
                        "--virtual-time-budget=3000", "--dump-dom", gateway.url],
                       capture_output=True, text=True, timeout=120)
    dom = r.stdout
    assert r.returncode == 0 and "<html" in dom, r.stderr[-2000:]
    print(dom[dom.index("<body"):][:3000])                  # shown when an assertion below fails
    def text_of(element_id: str) -> str:
        m = re.search(rf'id="{element_id}"[^>]*>([^<]*)<', dom)
        assert m is not None, f"#{element_id} not in the page"
        return m.group(1)
    assert text_of("error") == ""
    assert text_of("height") == f"{HEIGHT_M:.2f}"
    doc = read_status(gateway.status_file)
    assert text_of("ceiling") == f"{doc['ceiling_m']:.1f}" and text_of("boundary") == f"{doc['boundary_m']:.1f}"
    assert text_of("version") == doc["version"]
    assert re.fullmatch(r"(\d+ ms old|STALE), OFFBOARD, armed", text_of("state")), text_of("state")  # STALE: a
    # loaded machine can starve the fake vehicle's 20 Hz thread past state_timeout (0.2 s) at that moment
    assert text_of("activity") in ("idle", "passing", "LIMITING", "FALLBACK")
    assert 'data-link="vehicle"' in dom and 'data-link="gcs"' in dom
    assert "MONITOR-ONLY" in dom and "relaxed: AG_MONITOR" in dom
    assert re.search(r'<tbody id="texts"><tr>.*?relaxed', dom), "the last interventions are listed"
    assert re.search(r'<body[^>]* data-updated="\d+(\.\d+)?"', dom), "the script ran"
