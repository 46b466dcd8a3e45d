"""touchdownd: autonomous multirotor landing from a gimbal camera.

The core (``geometry``, ``perception``, ``policy``) is pure; adapters at the
edge (simulator, autopilot, camera, disk) feed it typed records from
``touchdownd.records``.
"""

__version__ = "0.1.0"


def init(mpstate: object) -> object:
    """MAVProxy's ``module load touchdownd`` (it imports ``touchdownd`` and calls ``init``): the
    ground station's module, ``touchdownd.gcs.mavproxy_touchdownd`` (imports nothing else of touchdownd)."""
    from touchdownd.gcs.mavproxy_touchdownd import init as module_init

    return module_init(mpstate)
