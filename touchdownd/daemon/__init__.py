"""The daemon (``touchdownd run``), one home per responsibility.

* ``commands``: where every command enters (MAVLink and the status socket),
  checked before anything is queued;
* ``control``: the 20 Hz tick (supervisor, policy, setpoints) and the
  engagement's lifecycle;
* ``detection``: camera frames -> detection worker -> newest detection;
* ``app``: the wiring (``Daemon``), the status snapshot, run and shutdown.
"""

from touchdownd.daemon.app import Daemon, install_signal_handlers

__all__ = ["Daemon", "install_signal_handlers"]
