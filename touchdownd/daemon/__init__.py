"""The daemon (``touchdownd run``), one home per responsibility.

Where a command enters and where a setpoint leaves:

* ``commands``: every operator command (MAVLink and the status socket) is
  checked here as it arrives, before anything is queued;
* ``control``: the 20 Hz tick -- ``supervisor`` (who may command the
  vehicle, and when to stop) first, then the policy, then the setpoints --
  and the engagement's lifecycle;
* ``detection``: camera frames -> detection worker -> newest detection;
* ``app``: the wiring (``Daemon``), the status snapshot, run and shutdown.

Beside them, the daemon's I/O: ``camera`` (frame sources), ``status`` (the
JSON-lines status socket), ``recorder`` (flight logs per engagement) and
``sdnotify`` (systemd). The vehicle adapters are in ``touchdownd.vehicle``.

Nothing is imported here, so ``touchdownctl`` (which needs only
``status``) does not load the daemon: import ``touchdownd.daemon.app``.
"""
