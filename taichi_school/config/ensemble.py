"""Ensembles: the per-replica control parameters, replica expansion and the grid.

``ensemble.replicas`` copies of the school run side by side, each with its own
seed. A *control parameter* may differ between replicas: it is given per replica
(``model.zeta: [0.1, 0.5]`` with ``ensemble.replicas: 2``) or as a grid
(``ensemble.grid: {zeta: [0.1, 0.5, 1.0]}``); the batch then holds
``replicas * prod(len(grid lists))`` replicas: the Cartesian product of the grid
in the order of the control parameters (outermost first), each point repeated
``replicas`` times consecutively. A grid entry replaces the scalar model value of
that parameter.

The control parameters are the fields of the ``model`` section typed
``PerReplica[...]``, in their order of declaration: today ``N_u``, ``lambda`` and
``zeta``. :func:`control_parameters` reads them off the schema, and everything
else is derived from that one table: the keys and value types of
``ensemble.grid`` (:func:`grid_field_type`), the per-replica list checks
(:func:`per_replica_problems`), :func:`n_replicas`, :func:`replica_parameters`
(one array per parameter, int32 for an integer parameter, float64 otherwise),
the ``--set`` override rules of :mod:`.load` and the messages of :mod:`.messages`.

Adding a control parameter therefore takes ONE edit on the config side: type its
field as per replica in :mod:`.schema`, e.g. ``v_a: PerReplica[PosFloat] = 5.0``
instead of ``v_a: PosFloat = 5.0``. A scalar value keeps its canonical JSON, so
configs that do not use the new freedom keep their hash and run folder.

:func:`replica_seeds` gives every replica its own 32-bit seed.
"""
from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass
from typing import Annotated, Any, Optional, Union, get_args, get_origin

import numpy as np
from pydantic import AfterValidator, ConfigDict
from typing_extensions import TypedDict

from .fields import expected, list_of
from .messages import format_value

__all__ = ["PerReplica", "ControlParameter", "control_parameters", "grid_field_type", "n_replicas",
           "replica_parameters", "replica_seeds", "per_replica_problems"]


class _PerReplicaMarker:
    """Annotated metadata of a per-replica field (also marks its JSON schema, so the
    messages can say "or a list of them (one per replica)")."""

    def __repr__(self) -> str:
        return "PER_REPLICA"

    def __get_pydantic_json_schema__(self, core_schema, handler):
        schema = handler(core_schema)
        schema["per_replica"] = True
        return schema


PER_REPLICA = _PerReplicaMarker()


class PerReplica:
    """``PerReplica[T]``: one value of type T for all replicas, or a non-empty list of
    them, one per replica. A model field of this type is a control parameter."""

    def __class_getitem__(cls, element):
        return Annotated[Union[element, list_of(element, min_length=1)], PER_REPLICA]


@dataclass(frozen=True)
class ControlParameter:
    """One per-replica control parameter: its YAML ``key`` (``"lambda"``), the
    ``attr`` of the model section (``"lambda_"``), the ``element`` type of one value,
    the numpy ``dtype`` of its :func:`replica_parameters` array, its ``default`` (the
    field's scalar default) and its ``description`` (the field's: meaning and units)."""

    key: str
    attr: str
    element: Any
    dtype: type
    default: Any = None
    description: str = ""


def _base_type(annotation):
    while get_origin(annotation) is Annotated:
        annotation = get_args(annotation)[0]
    return annotation


@functools.cache
def control_parameters(model_section: type) -> tuple[ControlParameter, ...]:
    """The control parameters of a model section class: its ``PerReplica`` fields,
    in declaration order (the order of the grid's Cartesian product)."""
    table = []
    for attr, field in model_section.model_fields.items():
        if any(m is PER_REPLICA for m in field.metadata):
            element = get_args(field.annotation)[0]
            dtype = np.int32 if _base_type(element) is int else np.float64
            table.append(ControlParameter(field.alias or attr, attr, element, dtype, field.get_default(),
                                          field.description or ""))
    return tuple(table)


def grid_field_type(model_section: type):
    """The type of ``ensemble.grid``: None, or a mapping with any of the control
    parameters' keys, each a non-empty list of values of that parameter (unknown
    keys refused); an empty mapping reads as None."""
    table = control_parameters(model_section)
    keys = ", ".join(p.key for p in table)
    grid = TypedDict("EnsembleGrid", {p.key: list_of(p.element, min_length=1) for p in table}, total=False)
    grid.__pydantic_config__ = ConfigDict(extra="forbid")
    return Annotated[Optional[grid], AfterValidator(lambda g: g or None),
                     expected(f"a mapping with any of the keys {keys}, each a non-empty list of values")]


def n_replicas(ensemble) -> int:
    """Total replicas in the batch: ``ensemble.replicas * prod(len(grid lists))``."""
    n = ensemble.replicas
    for values in (ensemble.grid or {}).values():
        n *= len(values)
    return n


def per_replica_problems(model, ensemble) -> list[str]:
    """Message lines for per-replica lists that clash with the grid or have the
    wrong length (one value per ``ensemble.replicas``)."""
    grid, R, lines = ensemble.grid or {}, ensemble.replicas, []
    for p in control_parameters(type(model)):
        value = getattr(model, p.attr)
        if not isinstance(value, list):
            continue
        if p.key in grid:
            lines.append(f"model.{p.key} = {format_value(value)}: a per-replica list cannot be combined "
                         f"with ensemble.grid.{p.key}; give one or the other")
        elif len(value) != R:
            lines.append(f"model.{p.key} = {format_value(value)}: a per-replica list needs one value per "
                         f"replica (ensemble.replicas = {R}), got {len(value)}")
    return lines


def replica_parameters(model, ensemble) -> dict[str, np.ndarray]:
    """Control parameters of every replica, by key in table order, arrays of shape
    (n_replicas,). Replica r belongs to grid point ``r // ensemble.replicas``
    (Cartesian product in table order, outermost first) and takes entry
    ``r % ensemble.replicas`` of a per-replica list."""
    table = control_parameters(type(model))
    grid, R = ensemble.grid or {}, ensemble.replicas
    axes = [grid.get(p.key, [None]) for p in table]
    out: dict[str, list] = {p.key: [] for p in table}
    for point in itertools.product(*axes):
        for k in range(R):
            for p, g in zip(table, point):
                if g is None:
                    v = getattr(model, p.attr)
                    g = v[k] if isinstance(v, list) else v
                out[p.key].append(g)
    return {p.key: np.asarray(out[p.key], dtype=p.dtype) for p in table}


def replica_seeds(seed: int, n: int, first: int = 0) -> list[int]:
    """One 32-bit seed per replica: replica r uses
    ``int(np.random.SeedSequence([seed, first + r]).generate_state(1)[0])``, so a
    replica's seed depends only on the base seed and its sample index ``first + r``."""
    return [int(np.random.SeedSequence([seed, first + r]).generate_state(1)[0]) for r in range(n)]
