"""Simulated tilt-rotor bicopter (the paper's 6-DOF model) that speaks MAVLink over UDP like a PX4 vehicle."""
