"""The compile-time constants of Eq. (1) the stepping kernels are built with.

The kernels read a fixed parameter as ``model.<name>`` (a constant folded into the code)
and a per-replica control parameter as ``replica.<name>[r]`` (a field, see
:mod:`taichi_school.engine.state`).
"""
from __future__ import annotations

import collections
import functools
import keyword


def model_constants(model, per_replica, dt: float):
    """The fixed parameters of Eq. (1) and the step, baked into the kernels (``model.<name>``).

    Every float of the model section that is not a per-replica control parameter, in the
    section's order, then ``dt``: today r_e, r_b, r_a, v0, v_r, v_a, tau, tau0 and dt. A
    parameter made per-replica leaves this tuple by itself (kernels then read it as
    ``replica.<name>[r]``).

    Parameters
    ----------
    model : taichi_school.config.ModelConfig
        ``cfg.model`` (lengths in r_e, times in tau0).
    per_replica : Mapping[str, numpy.ndarray]
        ``cfg.replica_parameters()``; its keys are left out.
    dt : float
        The RK4 time step, in tau0.

    Returns
    -------
    ModelConstants
        A named tuple of floats, one per name (``lambda`` would be ``lambda_``).
    """
    section = model.model_dump(by_alias=True)
    values = {replica_field_name(k): v for k, v in section.items()
              if isinstance(v, float) and k not in per_replica}
    values["dt"] = float(dt)
    return _model_constants_type(tuple(values))(**values)


@functools.lru_cache(maxsize=None)
def _model_constants_type(names: tuple):
    return collections.namedtuple("ModelConstants", names)


def replica_field_name(parameter: str) -> str:
    """The ``ReplicaFields`` attribute (and kernel name, ``replica.<name>[r]``) of a
    control parameter: the parameter's own name, with a trailing underscore when it
    is a Python keyword (``lambda`` -> ``lambda_``)."""
    return parameter + "_" if keyword.iskeyword(parameter) else parameter
