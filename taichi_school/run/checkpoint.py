"""``checkpoint.npz``: the full state plus each writer's record count and accumulator state."""
from __future__ import annotations

CHECKPOINT = "checkpoint.npz"
