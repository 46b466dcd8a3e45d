"""Ground stations' side of touchdownd: what an operator's own ground station needs.

* ``mavproxy_touchdownd``: the MAVProxy module (``module load touchdownd``): ``touchdownd land
  [PAD]``, ``terrain``, ``abort``, ``status``, aimed at the daemon's component (191);
* ``qgc/touchdownd-actions.json``: QGroundControl's MAVLink actions (Fly View buttons).

Nothing here imports the daemon or anything beyond the standard library (MAVProxy's own
``mp_module`` is imported by the module's ``init``), so a ground-station computer can use it
from a plain ``pip install --no-deps`` of touchdownd (docs/ground-stations.md).
"""

from pathlib import Path

QGC_ACTIONS = Path(__file__).resolve().parent / "qgc" / "touchdownd-actions.json"
