"""touchdownd: autonomous multirotor landing from a gimbal camera.

The core (``geometry``, ``perception``, ``policy``) is pure; adapters at the
edge (simulator, autopilot, camera, disk) feed it typed records from
``touchdownd.records``.
"""

__version__ = "0.1.0"
