"""Velocity commands on their way to CHAMP, one module per stage.

- ``teleop.py``: team teleoperation (the payload's twist -> both robots' rigid commands) and the
  keyboard's key -> twist mapping.
- ``mux.py``: the per-robot command mux (STOP > teleop with deadman > auto; SLOW scaling).
- ``bridge.py``: the CHAMP bridge's ramp, clamp and watchdog.

Nothing is imported here, so each stage loads only what it needs.
"""
