"""Scripted MAVLink peers and the fault/fuzz campaign run against the daemon.

``peers``: a fake ArduPilot/PX4 autopilot and ground stations (pymavlink on
loopback) that the contract tests and ``touchdownd bench faults`` drive.
"""
