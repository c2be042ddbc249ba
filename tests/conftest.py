"""pytest configuration shared by every test."""

import os

# pymavlink speaks MAVLink 1 until it receives a v2 frame unless this is set before mavutil is imported.
os.environ.setdefault("MAVLINK20", "1")
