"""The lower level of CQTD (paper Eqs. 5-6): each robot tracks its part of the team plan.

- ``reference.py``: the plan sampled at a reference time (positions, headings, feed-forward
  body-frame velocities, SPEC 5.1 interpolation).
- ``controller.py``: the body-frame PID + feed-forward tracker whose commands are scaled into
  the robot's anisotropic velocity limits keeping their direction (Eq. 6).
- ``progress.py``: the team's shared progress clock along the plan.
"""
