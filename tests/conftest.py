"""pytest configuration shared by every test."""

import os
import tempfile

# pymavlink speaks MAVLink 1 until it receives a v2 frame unless this is set before mavutil is imported.
os.environ.setdefault("MAVLINK20", "1")

# A gateway started without --log-dir persists GCS parameter sets under $XDG_CONFIG_HOME/altguard: give the
# test session (and every process it starts) a private one, so a developer's saved settings never change a
# test and no test leaves settings behind.
os.environ["XDG_CONFIG_HOME"] = tempfile.mkdtemp(prefix="altguard-test-xdg-")
