"""What every command module shares: the program name and path display."""
from __future__ import annotations

PROG = "taichi-school"
