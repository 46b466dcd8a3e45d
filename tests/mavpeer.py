"""The scripted MAVLink peers live in the package (the fault benchmark uses them too)."""

from touchdownd.faults.peers import COPTER, COPTER_NAMES, FakeCopter, FakeGCS, Received, poll  # noqa: F401
