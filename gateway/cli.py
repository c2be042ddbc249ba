"""`gateway` command line: route MAVLink between GCSs and one vehicle, filtering every thrust setpoint.

    gateway [--vehicle URL] [--gcs URL ...] [--config FILE] [--log-dir DIR] [--no-tlog]
            [--param-file FILE|none] [--monitor-only] [--status-interval S] [-v|-q]
            [--status-file PATH|none] [--http [HOST:]PORT]
    gateway --print-config [--config FILE] [--param-file FILE]      gateway --print-service      gateway --version

URLs as MAVProxy/pymavlink write them: udpin:HOST:PORT, udpout:HOST:PORT (udpbcast:BCAST:PORT), tcp:HOST:PORT,
tcpin:HOST:PORT, DEVICE[,BAUD][,rtscts] or DEVICE:BAUD; also `links: {vehicle: URL, gcs: [URL, ...]}` in the
config, which the options override. Defaults: vehicle udpin:0.0.0.0:14540, GCS udpin:0.0.0.0:14550. A bad URL, a bad
config file or option: one line on stderr, exit code 2 (EXIT_USAGE: the unit does not restart on it); a
link that cannot be made (a port in use, a host not resolved, a device refused): exit code 3 (EXIT_LINK).
A serial device that is not there yet is waited for (gateway.mavlink.serial_link). SIGINT/SIGTERM: clean
shutdown (flight log flushed), exit code 0. A short status line goes to stderr every `--status-interval`
seconds (default 1; 0: none; `-q` implies 0); `-v` prints the full line and adds informational log lines
(links connecting), `-vv` debug. Every STATUSTEXT the gateway sends is logged at its priority, and one
start banner (gateway.journal, gateway.banner).

Machine-readable status (gateway.status_json): `--status-file PATH` is replaced every second (default
$RUNTIME_DIRECTORY/status.json under systemd, else none); `--http [HOST:]PORT` serves /status.json,
/metrics and a live page (gateway.http_status; loopback for a bare PORT; the `http` extra). Under systemd
(Type=notify) the gateway sends READY=1 and, with WatchdogSec, WATCHDOG=1 from the router's loop
(gateway.notify).

The configuration is the packaged defaults (`gateway --print-config` prints them, with their comments) or
`--config FILE`; `--print-config` with `--config` or parameter overrides prints the configuration in force
as YAML, loadable again with `--config`.

With `--log-dir DIR` the gateway writes DIR/gateway-flight-STAMP.csv (one row per filter decision) and
DIR/gateway-STAMP.tlog (the vehicle link both ways, MAVProxy format; `--no-tlog` leaves it out: it costs
about 2 us of CPU per frame). `altguard-plot DIR` (tools/plot_flight.py) draws them.

Parameters set from a GCS (PARAM_SET to component 191) are persisted to the parameter file and applied
over the config file at the next start: `--param-file FILE`; by default `DIR/params.yaml` with
`--log-dir DIR`, else `$XDG_CONFIG_HOME/altguard/params.yaml` (`~/.config/altguard/params.yaml`);
`--param-file none` applies sets live without persisting them. Overrides found at start are listed on
stderr; delete the file to return to the config file's values.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import signal
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import yaml

from gateway import __version__, journal
from gateway.app import Gateway, build
from gateway.banner import start_banner
from gateway.config import DEFAULT_CONFIG_PATH, GatewayConfig, load_config
from gateway.mavlink import dataplane
from gateway.mavlink.links import Link, LinkError, open_link, parse_url
from gateway.notify import Notifier
from gateway.service import gateway_command, home_warning, unit_text
from gateway.status_json import StatusPublisher, status_file_path, status_publisher
from gateway.params import load_overrides, read_overrides, split_overrides
from gateway.safety import prediction
from gateway.safety.config import ConfigError

if TYPE_CHECKING:
    from gateway.http_status import StatusServer
    from gateway.mavlink.router import Router

DEFAULT_VEHICLE = "udpin:0.0.0.0:14540"
DEFAULT_GCS = "udpin:0.0.0.0:14550"
DEFAULT_STATUS_INTERVAL_S = 1.0
SERVICE_UNIT_PATH = DEFAULT_CONFIG_PATH.with_name("altguard-gateway.service")
EXIT_USAGE = 2      # usage or configuration: restarting cannot help (the unit's RestartPreventExitStatus)
EXIT_LINK = 3       # a link could not be made: a port in use, a host not resolved, a device refused
STATUS_PERIOD_S = 1.0   # s between status documents (file, HTTP) and systemd STATUS= updates


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="gateway", description="MAVLink altitude safety gateway (HOCBF filter).")
    ap.add_argument("--version", action="version",
                    version=f"altguard gateway {__version__} (data plane {dataplane.describe()}, "
                            f"safety kernel {prediction.PRIOR_IMPL})")
    ap.add_argument("--vehicle", default=None, metavar="URL",
                    help=f"link to the vehicle (default: links.vehicle of the config, else {DEFAULT_VEHICLE})")
    ap.add_argument("--gcs", action="append", metavar="URL",
                    help=f"link to GCSs, repeatable (default: links.gcs of the config, else {DEFAULT_GCS})")
    ap.add_argument("--config", type=Path, default=None, metavar="FILE",
                    help="gateway YAML (default: the packaged defaults, see --print-config)")
    ap.add_argument("--print-config", action="store_true",
                    help="print the configuration in force as YAML and exit")
    ap.add_argument("--print-service", action="store_true",
                    help="print the packaged systemd unit (altguard-gateway.service), ExecStart naming this "
                         "gateway, and exit")
    ap.add_argument("--log-dir", type=Path, default=None, metavar="DIR",
                    help="write the flight log (one CSV row per filter decision) and a .tlog here")
    ap.add_argument("--no-tlog", action="store_true", help="with --log-dir: no .tlog (flight log only)")
    ap.add_argument("--param-file", default=None, metavar="FILE",
                    help="persist parameters set from GCSs here and apply them at start (default: "
                         "DIR/params.yaml with --log-dir, else ~/.config/altguard/params.yaml; 'none': "
                         "do not persist)")
    ap.add_argument("--monitor-only", action="store_true",
                    help="change nothing: forward every frame as it arrived, log what the filter would do")
    ap.add_argument("--status-interval", type=float, default=None, metavar="S",
                    help=f"seconds between status lines on stderr (default {DEFAULT_STATUS_INTERVAL_S:g}; "
                         "0: none)")
    ap.add_argument("--status-file", default=None, metavar="PATH",
                    help="the JSON status, replaced every second (default: $RUNTIME_DIRECTORY/status.json "
                         "under systemd, else none; 'none': none)")
    ap.add_argument("--http", default=None, metavar="[HOST:]PORT",
                    help="serve /status.json, /metrics and a live status page (a bare PORT: 127.0.0.1; "
                         "needs the http extra)")
    noise = ap.add_mutually_exclusive_group()
    noise.add_argument("-v", "--verbose", action="count", default=0,
                       help="the full status line and more log lines: -v informational (links), -vv debug")
    noise.add_argument("-q", "--quiet", action="store_true", help="errors and warnings only, no status line")
    return ap


def param_file_path(param_file: str | None, log_dir: Path | None) -> Path | None:
    """Where parameter sets are persisted (see the module docstring); None: not persisted."""
    if param_file is not None:
        return None if param_file.lower() == "none" else Path(param_file)
    if log_dir is not None:
        return log_dir / "params.yaml"
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "altguard" / "params.yaml"


def config_yaml(config: GatewayConfig) -> str:
    """`config` as a YAML document that `load_config` reads back to an equal configuration: one mapping per
    section (every field of GatewayConfig that is itself a dataclass)."""
    def plain(value: Any) -> Any:
        if isinstance(value, Mapping):
            return {k: plain(v) for k, v in value.items()}
        return list(map(plain, value)) if isinstance(value, (tuple, list)) else value
    doc = {f.name: {g.name: plain(getattr(section, g.name)) for g in dataclasses.fields(section)}
           for f in dataclasses.fields(config)
           if f.compare and dataclasses.is_dataclass(section := getattr(config, f.name))}
    return f"# altguard gateway configuration in force (from {config.source})\n" + yaml.safe_dump(
        doc, sort_keys=False, default_flow_style=False)


def status_interval(args: argparse.Namespace) -> float:
    """Seconds between status lines (0: none): `--status-interval`, 0 with `-q`, else the default."""
    if args.status_interval is not None:
        return args.status_interval
    return 0.0 if args.quiet else DEFAULT_STATUS_INTERVAL_S


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.print_service:
        command = gateway_command()
        if (warning := home_warning(command)) is not None:
            print(f"gateway: warning: {warning}", file=sys.stderr)
        sys.stdout.write(unit_text(command))
        return 0
    journal.setup(args.verbose, args.quiet)
    interval = status_interval(args)
    if not (interval == 0.0 or 0.05 <= interval <= 3600.0):
        _error(f"--status-interval {interval:g}: must be 0 or 0.05..3600 s")
        return EXIT_USAGE
    try:
        http = None
        if args.http is not None:     # imported only then: http.server costs ~0.1 s of the start
            from gateway.http_status import parse_address, require_extra
            http = parse_address(args.http)
            require_extra()
    except (ValueError, ImportError) as e:
        _error(f"{e}")
        return EXIT_USAGE
    param_file = param_file_path(args.param_file, args.log_dir)
    try:
        config = load_config(args.config)
        overrides = read_overrides(param_file) if param_file is not None else {}
        if overrides:
            kept, _ignored = split_overrides(config, overrides)    # the ignored ones: said by the ParamServer
            config = load_overrides(param_file, config)
            if kept and not args.print_config:
                listed = ", ".join(f"{k}={v}" for k, v in sorted(kept.items()))
                print(journal.prefixed(f"gateway: parameter overrides from {param_file}: {listed}",
                                       journal.NOTICE_PRIORITY), file=sys.stderr)
    except ConfigError as e:
        _error(f"bad config: {e}")
        return EXIT_USAGE
    if args.monitor_only:
        config = config.with_monitor_only(True)
    if args.print_config:
        if args.config is None and not overrides and not args.monitor_only and not (args.vehicle or args.gcs):
            sys.stdout.write(DEFAULT_CONFIG_PATH.read_text(encoding="utf-8"))   # the defaults, commented
            return 0
        try:                                  # the links in force: the options over the config's links:
            config = dataclasses.replace(config, links=dataclasses.replace(
                config.links, vehicle=args.vehicle or config.links.vehicle, gcs=args.gcs or config.links.gcs))
        except ConfigError as e:
            _error(f"bad config: {e}")
            return EXIT_USAGE
        sys.stdout.write(config_yaml(config))
        return 0

    try:                                      # ALTGUARD_DATAPLANE asks for what can run (gateway.mavlink.dataplane)
        dataplane.selected()
    except dataplane.DataPlaneError as e:
        _error(f"{e}")
        return EXIT_USAGE
    gcs_urls = args.gcs or list(config.links.gcs) or [DEFAULT_GCS]
    try:                                      # a bad URL is a usage error, found before any link opens
        specs = [parse_url(u) for u in (args.vehicle or config.links.vehicle or DEFAULT_VEHICLE, *gcs_urls)]
    except LinkError as e:
        _error(f"{e}")
        return EXIT_USAGE
    links: list[Link] = []
    try:
        links.append(open_link(specs[0], "vehicle"))
        for i, spec in enumerate(specs[1:]):
            links.append(open_link(spec, f"gcs{i}" if len(gcs_urls) > 1 else "gcs"))
    except LinkError as e:
        _error(f"{e}")
        for link in links:
            link.close()
        return EXIT_LINK

    try:
        router, gateway = build(config, links, log_dir=args.log_dir, param_file=param_file, tlog=not args.no_tlog)
    except (ConfigError, ImportError, OSError) as e:
        if isinstance(e, ConfigError):
            _error(f"bad config: {e}")
        elif isinstance(e, ImportError):       # an optional extra the configuration needs (the OSQP path)
            _error(f"{e}")
        else:
            _error(f"cannot write the flight log in {args.log_dir}: {e.strerror or e}")
        for link in links:
            link.close()
        return EXIT_USAGE
    if interval > 0.0:
        line = gateway.status_line if args.verbose else gateway.status_short
        router.call_every(interval, lambda: print(journal.prefixed(line(), journal.INFO_PRIORITY), file=sys.stderr,
                                                   flush=True))
    publisher = status_publisher(gateway, status_file_path(args.status_file))
    server: StatusServer | None = None
    if http is not None:
        from gateway.http_status import StatusServer
        try:
            server = StatusServer(*http, lambda: publisher.latest)
        except OSError as e:
            _error(f"--http {args.http}: cannot listen: {e.strerror or e}")
            gateway.close()
            for link in links:
                link.close()
            router.close()
            return EXIT_LINK
    notifier = Notifier()

    def on_signal(_signum: int, _frame: object) -> None:
        router.stop()

    # before the banner: a SIGTERM right after it (a quick `systemctl stop`) still closes the logs and exits 0
    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        _start_services(gateway, router, publisher, server, notifier)
        router.run()
    finally:
        notifier.stopping()
        try:
            gateway.hand_over()        # the vehicle to its hold mode, not to its loss timer on the last command
        except Exception:              # a failed hand-over must not keep the logs from closing
            logging.getLogger("gateway").exception("hand-over on stop failed")
        for s, handler in previous.items():
            signal.signal(s, handler)
        if server is not None:
            server.close()
        gateway.close()
        for link in links:
            link.close()
        router.close()
        print(journal.prefixed(f"gateway: stopped. {gateway.status_line()}", journal.NOTICE_PRIORITY), file=sys.stderr,
              flush=True)
        notifier.close()
    return 0


def _error(text: str) -> None:
    """One line on stderr: `gateway: text`, at priority err in the journal."""
    print(journal.prefixed(f"gateway: {text}", journal.ERR), file=sys.stderr, flush=True)


def _start_services(gateway: Gateway, router: Router, publisher: StatusPublisher, server: StatusServer | None,
                    notifier: Notifier) -> None:
    """The start banner; the status document every STATUS_PERIOD_S (and systemd's STATUS= with the short
    line); the HTTP server; READY=1 from the router's first loop turn, WATCHDOG=1 from a router timer."""
    url = None if server is None else "http://{}:{}/".format(*server.address)
    logging.getLogger(f"{journal.OPERATOR}.banner").log(
        journal.NOTICE, "%s", start_banner(gateway.config, gateway.status.links, gateway.params.relaxed_status, url))

    def publish() -> None:
        now = gateway.clock()
        publisher.publish(now)
        notifier.notify(STATUS=publisher.view.short_text(now))       # `systemctl status` shows it

    publisher.publish(gateway.clock())
    router.call_every(STATUS_PERIOD_S, publish)
    if server is not None:
        server.start()
    if notifier.watchdog_period_s is not None:
        router.call_every(notifier.watchdog_period_s, notifier.watchdog)
    router.call_soon(lambda: notifier.ready("routing"))


if __name__ == "__main__":
    sys.exit(main())
