"""The sanity check after every chunk: every state finite, every speed <= SPEED_LIMIT v0."""
from __future__ import annotations

import numpy as np

#: A speed above SPEED_LIMIT * v0 is far beyond any the model reaches: the run stops.
SPEED_LIMIT = 100.0


class Blowup(Exception):
    """The state failed :func:`check_state` (the message names replica, agent and time)."""


def check_state(state: dict, v0: float, limit: float = SPEED_LIMIT):
    """None if every replica's state is finite with speeds <= ``limit * v0``,
    else ``(replica, agent, description)`` of the first offending agent."""
    v = state["velocities"]
    bad_v = ~np.all(np.isfinite(v), axis=-1)
    bad_x = ~np.all(np.isfinite(state["wrapped_positions"]), axis=-1)
    bad_a = ~(np.isfinite(state["attraction"]) & np.isfinite(state["timer"]))
    bad = bad_v | bad_x | bad_a
    if np.any(bad):
        r, i = (int(k) for k in np.argwhere(bad)[0])
        if bad_v[r, i]:
            what = f"velocity {tuple(float(x) for x in v[r, i])} is not finite"
        elif bad_x[r, i]:
            what = f"position {tuple(float(x) for x in state['wrapped_positions'][r, i])} is not finite"
        else:
            what = (f"attraction {float(state['attraction'][r, i])} / timer "
                    f"{float(state['timer'][r, i])} is not finite")
        return r, i, what
    speed = np.sqrt(np.sum(np.asarray(v, dtype=np.float64) ** 2, axis=-1))
    fast = speed > limit * v0
    if np.any(fast):
        r, i = (int(k) for k in np.argwhere(fast)[0])
        return r, i, f"speed {float(speed[r, i]):.6g} exceeds {limit:g} v0 = {limit * v0:g}"
    return None
