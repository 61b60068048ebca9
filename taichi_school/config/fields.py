"""The value types the schema is written in: pydantic-native types with YAML's notion of values.

- :func:`integer` / :func:`number`: ``Annotated[int|float, Field(ge=.., gt=.., le=..)]``.
  Numbers follow YAML: a bool or a string is not a number, an integral float
  (``3e3``) is an integer, NaN and infinities are refused.
- :func:`list_of`: a list (or a tuple, not a set) with ``min_length``/``max_length``.
- :func:`rule`: an after-validator for a rule pydantic cannot declare; its error
  type is worded by :mod:`.messages` from the field's description.
- :func:`note` / :func:`expected`: ``json_schema_extra`` that adds to, or replaces,
  the description :mod:`.messages` derives from the constraints.
- :func:`state_file_problems`: what the file of ``initial.path`` must hold.
- :func:`attraction_period_problems`: what ``integrator.dt`` must be for ``model.tau``.
"""
from __future__ import annotations

import math
import os
import unicodedata
from pathlib import Path
from typing import Annotated, Optional

import numpy as np
from pydantic import AfterValidator, BeforeValidator, Field
from pydantic_core import PydanticCustomError, PydanticKnownError

from ..engine.statefile import open_npz

__all__ = ["integer", "number", "list_of", "rule", "note", "expected", "Number", "PosFloat", "NonNegFloat",
           "PosInt", "NonNegInt", "Vector3", "Range", "RunName", "FilePath",
           "state_file_problems", "attraction_period_problems"]


def _yaml_number(error_type: str):
    """Let only numbers through (a bool or a string is not one, though pydantic's lax int
    would take it); an integral float (``3e3``) becomes an int of any size."""
    def gate(value):
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise PydanticKnownError(error_type)
        if error_type == "int_type" and isinstance(value, (float, np.floating)) and float(value).is_integer():
            return int(value)
        return value
    return BeforeValidator(gate)


def _yaml_sequence(value):
    """Let only lists and tuples through to pydantic's list (which would also take a set)."""
    if not isinstance(value, (list, tuple)):
        raise PydanticKnownError("list_type")
    return value


def integer(**bounds):
    """An integer (an integral float such as 3e3 counts) with pydantic bounds ``ge``, ``le`` ..."""
    return Annotated[int, Field(**bounds), _yaml_number("int_type")]


def number(**bounds):
    """A finite number (an int or a float, not a bool or a string) with pydantic bounds."""
    return Annotated[float, Field(strict=True, allow_inf_nan=False, **bounds), _yaml_number("float_type")]


def list_of(element, **lengths):
    """A list (or tuple) of ``element`` values, with ``min_length`` / ``max_length``."""
    return Annotated[list[element], Field(fail_fast=True, **lengths), BeforeValidator(_yaml_sequence)]


def rule(error_type: str, holds):
    """An after-validator for a rule pydantic cannot declare; the field's description
    (its ``note`` or ``expected``) words it."""
    def check(value):
        if value is not None and not holds(value):
            raise PydanticCustomError(error_type, "breaks the rule of the field")
        return value
    return AfterValidator(check)


Number = number()
PosFloat = number(gt=0)
NonNegFloat = number(ge=0)
PosInt = integer(ge=1)
NonNegInt = integer(ge=0)


def note(text: str):
    """Words appended to the field's derived description ("(the compiled maximum)")."""
    return Field(json_schema_extra={"note": text})


def expected(text: str):
    """The field's whole description, where the derived one would not say it right."""
    return Field(json_schema_extra={"expected": text})


Vector3 = list_of(Number, min_length=3, max_length=3)
Range = Annotated[list_of(Number, min_length=2, max_length=2), rule("not_increasing", lambda r: r[0] < r[1]),
                  expected("a list [low, high] of 2 numbers with low < high")]


def _run_name(v: str) -> bool:
    return (bool(v.strip()) and v not in (".", "..") and "/" not in v and "\\" not in v
            and not any(unicodedata.category(c) in _CONTROLS for c in v))


#: Unicode categories a run name may not hold: control characters (C0, DEL, C1: a newline,
#: an ANSI escape) and line or paragraph separators. The name becomes a folder name and is
#: printed on the terminal, where they would break lines or restyle it.
_CONTROLS = frozenset(("Cc", "Zl", "Zp"))

RunName = Annotated[Optional[Annotated[str, Field(strict=True)]], rule("run_name", _run_name),
                    expected("a non-empty string without '/', '\\' or control characters (a newline, "
                             "an escape ...; it names the run folder)")]
FilePath = Annotated[Optional[Annotated[str, Field(strict=True, min_length=1),
                                        expected("a path (a string)")]],
                     BeforeValidator(lambda v: os.fspath(v) if isinstance(v, os.PathLike) else v)]


def state_file_problems(path: str, N: int, R: int) -> list[str]:
    """Message lines for a state file (``initial.path``) that cannot start N agents in R
    replicas: an .npz with 'positions' and 'velocities' of shape (N, 3) or (R, N, 3)."""
    want = f"({N}, 3) or ({R}, {N}, 3) (model.N = {N}, {R} replica{'s' if R != 1 else ''})"
    try:
        data = open_npz(Path(path).expanduser())
    except Exception as exc:  # noqa: BLE001 - any unreadable file is a config mistake
        return [f"initial.path = {path!r}: cannot be read as an .npz file ({exc})"]
    if not isinstance(data, np.lib.npyio.NpzFile):
        return [f"initial.path = {path!r}: must be an .npz file with a 'positions' array"]
    with data:
        if "positions" not in data.files:
            return [f"initial.path = {path!r}: has no 'positions' array (it holds: "
                    f"{', '.join(data.files) or 'nothing'})"]
        if "velocities" not in data.files:
            return [f"initial.path = {path!r}: has no 'velocities' array (a state file needs "
                    f"positions and velocities; it holds: {', '.join(data.files)})"]
        lines = []
        for key in ("positions", "velocities"):
            shape = tuple(data[key].shape)
            if shape not in ((N, 3), (R, N, 3)):
                lines.append(f"initial.path = {path!r}: its {key} array has shape {shape}, "
                             f"the config needs {want}")
        return lines


def attraction_period_problems(tau: float, dt: float, rtol: float) -> list[str]:
    """Message lines for a step ``dt`` that the timer rule cannot keep an attraction period
    ``tau`` with: it holds an agent on for round(tau/dt) steps, at least 1
    (docs/model.md §2.2), so a period lasts ``tau`` only if tau/dt is a whole number >= 1
    (within ``rtol``); otherwise every period would silently be that many steps long."""
    n = tau / dt
    steps = max(1, math.floor(n + 0.5))
    why = (f"the timer rule holds an agent on for round(tau/dt), at least 1, steps per period "
           f"(docs/model.md §2.2): here {steps} step{'s' if steps != 1 else ''} = {steps * dt:g}, not "
           f"model.tau = {tau:g}")
    if n < 1.0 - rtol:
        return [(f"integrator.dt = {dt:g} is longer than model.tau = {tau:g}: an attraction period must "
                 f"last at least one step, so integrator.dt must be <= model.tau ({why})")]
    if abs(n - round(n)) > rtol * n:
        return [(f"model.tau = {tau:g}: must be a whole number of steps of integrator.dt = {dt:g} "
                 f"(tau/dt = {n:.10g}; {why})")]
    return []
