"""pytest configuration shared by every test."""

import os
import tempfile

# pymavlink speaks MAVLink 1 until it receives a v2 frame unless this is set before mavutil is imported.
os.environ.setdefault("MAVLINK20", "1")

# A gateway started without --log-dir persists GCS parameter sets under $XDG_CONFIG_HOME/altguard: give the
# test session (and every process it starts) a private one, so a developer's saved settings never change a
# test and no test leaves settings behind.
os.environ["XDG_CONFIG_HOME"] = tempfile.mkdtemp(prefix="altguard-test-xdg-")


# ---- `make test-fast` (`pytest --fast`): the edit-test loop, no processes and no sockets
# Tests over real processes or sockets are marked `e2e` (flights) or `io` (everything else that starts a
# process or opens a socket), flights in the lockstep world `world` (no sockets, but seconds of CPU each);
# --fast deselects the three and makes a socket or a process started by any other test fail loudly, so a
# test that needs them and is not marked shows itself.
import socket  # noqa: E402
import subprocess  # noqa: E402

import pytest  # noqa: E402


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--fast", action="store_true",
                     help="only tests without processes, sockets or world flights (deselect e2e, io, world)")


def pytest_configure(config: pytest.Config) -> None:
    if config.getoption("--fast"):
        expr = config.option.markexpr
        fast = "not e2e and not io and not world"
        config.option.markexpr = f"({expr}) and {fast}" if expr else fast


@pytest.fixture(autouse=True)
def _no_io_in_fast_mode(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> None:
    if not request.config.getoption("--fast"):
        return

    def refuse(*_args: object, **_kwargs: object) -> None:
        raise AssertionError(f"{request.node.nodeid} opens a socket or starts a process: mark it `io`")
    monkeypatch.setattr(socket, "socket", refuse)
    monkeypatch.setattr(subprocess.Popen, "__init__", refuse)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """xdist groups (`--dist loadgroup`): the real-time flights (mark e2e) share one group, so they run one
    after the other on one worker and two of them never compete for the cores in the middle of a flight;
    every other test is grouped with its module, whose tests may share a flight (module fixtures) and run
    in file order."""
    for item in items:
        group = "realtime" if item.get_closest_marker("e2e") is not None else item.nodeid.split("::", 1)[0]
        item.add_marker(pytest.mark.xdist_group(group))
