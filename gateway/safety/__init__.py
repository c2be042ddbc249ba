"""Altitude safety math (barriers, HOCBF, QP). Pure: knows nothing of MAVLink or I/O."""
