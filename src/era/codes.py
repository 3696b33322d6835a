"""Type and outcome codes shared by the world, the events and the metrics, and the engaged-step rule."""

from __future__ import annotations

from typing import Any

import numpy as np

#: Intruder type codes ``c`` of the event vector.
DRONE, BIRD, STATIC = 0, 1, 2


INTRUDER_TYPES = {"drone": DRONE, "bird": BIRD, "static": STATIC}


#: Event type codes of the world's planes: the ground (z = 0) and the optional ceiling. Their event is
#: the plane's nearest point, straight below (ground) or above (ceiling) the ego, at rest.
GROUND, CEILING = 3, 4


SURFACE_TYPES = {"ground": GROUND, "ceiling": CEILING}


#: Every valid type code ``c`` of an event (intruders, then planes).
EVENT_TYPES = (DRONE, BIRD, STATIC, GROUND, CEILING)


#: Per-step outcome codes.
SAFE, WARNING, COLLISION = 0, 1, 2


def is_engaged(intruder_in_list: Any, outcome: Any) -> Any:
    """Engaged step(s), the one definition (:mod:`era.eval.metrics` rates and the world's reward use it): an
    intruder in the event list (the ground alone does not count), or the step was not safe. Scalars or arrays
    of the same shape; bool."""
    return np.logical_or(intruder_in_list, np.asarray(outcome) != SAFE)


#: Hard ceiling on intruder slots per environment (the curriculum keeps at most 25 active).
INTRUDER_CAP = 25


EVENT_DIM = 13


#: Largest magnitude an observation may hold (m, m/s). Anything beyond is not a physical scene
#: and is refused: it would also overflow float32 inside the encoder.
MAX_MAGNITUDE = 1e6
