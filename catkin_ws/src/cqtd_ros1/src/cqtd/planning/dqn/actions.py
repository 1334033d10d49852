"""The ``dqn`` MDP's discrete actions, in the team frame of the robots' common heading h
(forward f = (cos h, sin h), left l = (-sin h, cos h)): ``step_m`` forward / back / left / right /
diagonally forward, turn the payload +-``turn_deg`` about its centre (headings turn along),
forward arcs (both at once), and a formation switch (both robots turn 90 deg in place)."""

import math
from enum import IntEnum

import numpy as np


class Action(IntEnum):
    """The discrete actions, in the team frame of the robots' heading h."""

    FORWARD = 0
    BACK = 1
    LEFT = 2
    RIGHT = 3
    FORWARD_LEFT = 4
    FORWARD_RIGHT = 5
    TURN_LEFT = 6      # payload psi and h + turn, centre fixed
    TURN_RIGHT = 7
    ARC_LEFT = 8       # forward and turn left in one segment
    ARC_RIGHT = 9
    SWITCH = 10        # both robots turn 90 deg in place (side-by-side <-> in line)


N_ACTIONS = len(Action)
_S = math.sqrt(0.5)
#: Per action: (forward, left) translation in step_m, payload turn in turn_deg units.
MOVES = np.array([(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (_S, _S, 0), (_S, -_S, 0),
                   (0, 0, 1), (0, 0, -1), (1, 0, 1), (1, 0, -1), (0, 0, 0)], dtype=np.float64)

#: Features: bearing (2), distance (2), goal offset (2), goal yaw (3), h - psi (2), mask (K).
N_FEATURES = 11 + N_ACTIONS
