"""The sanity check after every chunk: every state finite, every speed <= SPEED_LIMIT v0.

The check itself is the engine's (:func:`taichi_school.engine.sanity.check_state`, also
behind ``Simulation.step(check=True)``); the run adds the speed limit and its own error.
"""
from __future__ import annotations

from ..engine.sanity import SPEED_LIMIT, check_replicas, check_state

__all__ = ["SPEED_LIMIT", "Blowup", "check_state", "check_replicas"]


class Blowup(Exception):
    """The state failed :func:`check_state` (the message names replica, agent and time)."""
