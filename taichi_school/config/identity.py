"""A run's identity is its physics: the config keys that change what is computed.

Every key of a :class:`~.schema.RunConfig` is of one of three kinds:

- **identity** (:data:`IDENTITY`): ``model``, ``box``, ``integrator.dt``, ``initial``,
  ``ensemble`` (seed, replicas, first sample, grid) and ``backend.precision``. They make
  the run's hash (:func:`identity_hash`, the ``<hash8>`` of its folder name) and the state
  point of a sweep job (:func:`identity`): two configs with the same identity compute
  the same trajectory (bit for bit on the same arch).
- **session settings** (:data:`SESSION_KEYS`): ``name``, ``integrator.t_end`` /
  ``integrator.steps`` (the run's end: a later session may move it on, which extends a
  completed run), ``backend.arch``, ``backend.threads`` and ``output.checkpoint_every``.
  They may differ between the sessions of one run (the first one and each resume or
  extension); run.json records them per session.
- **recording settings** (every other key: ``output.observe_every``,
  ``output.trajectory_every``, ``output.cluster_link_distance``, ``render.*``,
  ``analysis.*``): what the run's files hold. They are not part of the identity, but
  the files were made with them, so a session that continues a run must keep them
  (:func:`recording_changes` lists the differences it is refused for).

This module imports neither Taichi nor pydantic models; it works on
:meth:`RunConfig.to_dict` dicts, so it also reads the configs that old run.json files hold.
"""
from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping

__all__ = ["IDENTITY", "SESSION_KEYS", "identity", "identity_json", "identity_hash", "flatten",
           "recording_settings", "recording_changes", "is_identity_key"]

#: The dotted config keys (sections or single keys) that make a run's identity.
IDENTITY = ("model", "box", "integrator.dt", "initial", "ensemble", "backend.precision")
#: The keys a later session of a run may change.
SESSION_KEYS = ("name", "integrator.t_end", "integrator.steps", "backend.arch", "backend.threads",
                "output.checkpoint_every")


def _as_dict(cfg) -> dict:
    return cfg.to_dict() if hasattr(cfg, "to_dict") else dict(cfg)


def _get(d: Mapping, dotted: str):
    for part in dotted.split("."):
        if not isinstance(d, Mapping) or part not in d:
            return _MISSING
        d = d[part]
    return d


_MISSING = object()


def identity(cfg) -> dict:
    """The identity of ``cfg`` (a RunConfig or its ``to_dict()``): a nested dict with
    the :data:`IDENTITY` keys at their config paths, e.g. ``{"model": {...}, "box":
    {"L": [...]}, "integrator": {"dt": 0.005}, ..., "backend": {"precision": "f64"}}``.
    It is the state point of a sweep job (``signac find model.zeta 0.1``)."""
    d = _as_dict(cfg)
    out: dict = {}
    for key in IDENTITY:
        value = _get(d, key)
        if value is _MISSING:
            continue
        *parents, last = key.split(".")
        node = out
        for p in parents:
            node = node.setdefault(p, {})
        node[last] = value
    return out


def identity_json(cfg) -> str:
    """:func:`identity` as JSON with sorted keys and no whitespace."""
    return json.dumps(identity(cfg), sort_keys=True, separators=(",", ":"), ensure_ascii=True,
                      allow_nan=False)


def identity_hash(cfg) -> str:
    """First 8 hex digits of the SHA-256 of :func:`identity_json`."""
    return hashlib.sha256(identity_json(cfg).encode("utf-8")).hexdigest()[:8]


def flatten(d: Mapping, prefix: str = "") -> dict:
    """``{"a": {"b": 1}}`` to ``{"a.b": 1}`` (lists are values)."""
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping) and v:
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _under(key: str, prefixes) -> bool:
    return any(key == p or key.startswith(p + ".") for p in prefixes)


def is_identity_key(key: str) -> bool:
    """Whether the dotted config ``key`` is (inside) an identity key."""
    return _under(key, IDENTITY)


def recording_settings(cfg) -> dict:
    """The recording settings of ``cfg``, flattened: dotted key to value."""
    flat = flatten(_as_dict(cfg))
    return {k: v for k, v in flat.items() if not _under(k, IDENTITY) and not _under(k, SESSION_KEYS)}


def recording_changes(recorded, cfg) -> list[str]:
    """Lines naming the recording settings in which ``cfg`` differs from ``recorded``
    (the config a run's files were made with), e.g. ``output.observe_every = 1.0
    (the run recorded 0.5)``; empty when a session of ``cfg`` may continue the run."""
    old, new = recording_settings(recorded), recording_settings(cfg)
    lines = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key, "(default)"), new.get(key, "(default)")
        if a != b:
            lines.append(f"{key} = {json.dumps(b)} (the run recorded {json.dumps(a)})")
    return lines
