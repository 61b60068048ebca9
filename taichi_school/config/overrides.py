"""Dotted overrides of a config (``--set key=value`` on the command line,
``overrides=`` of :func:`~taichi_school.config.load_config`): checked against the
schema's keys, parsed as YAML values, and applied over a config's mapping.

An override replaces whatever in the config lies at or below its key; a grid key
(``ensemble.grid.<key>``) replaces the grid entry of that key.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any, get_args

import yaml
from pydantic import BaseModel

from ..errors import ConfigError
from .ensemble import control_parameters
from .messages import format_value
from .schema import INITIAL_OPTIONS, ModelConfig, RunConfig
from .yamlfile import MAX_CONFIG_BYTES, _parse_yaml, shape_problem

#: Keys whose values stay strings in overrides (every other string is parsed as YAML).
STRING_KEYS = {"name", "initial.kind", "initial.path", "backend.arch", "backend.precision"}


def _fields_by_key(section: type[BaseModel]) -> dict:
    return {(f.alias or name): f for name, f in section.model_fields.items()}


def _section_in(annotation) -> type[BaseModel] | None:
    """The section (model class) a field holds, or None for a value."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in get_args(annotation):
        found = _section_in(arg)
        if found is not None:
            return found
    return None


def _grid_keys() -> list[str]:
    return [p.key for p in control_parameters(ModelConfig)]


def _override_target(parts: list[str]) -> str | None:
    """None if the dotted key names a config key, else the error text."""
    section: type[BaseModel] | None = RunConfig
    for i, part in enumerate(parts):
        where = ".".join(parts[:i])
        if section is None:
            if where == "ensemble.grid" and i == len(parts) - 1:
                if part in _grid_keys():
                    return None
                return f"unknown key; allowed keys: {', '.join(_grid_keys())}"
            return f"{where} is a value, not a section"
        fields = _fields_by_key(section)
        if part not in fields:
            return f"unknown key; allowed keys{' in ' + where if where else ''}: {', '.join(fields)}"
        section = _section_in(fields[part].annotation)
    return None


def parse_override_value(key: str, value):
    """An override's value: a string is read as YAML (``"0.5"`` -> 0.5, ``"[1, 2]"``
    -> [1, 2]), except for the string keys (``name``, ``backend.arch`` ...)."""
    if isinstance(value, str) and key not in STRING_KEYS:
        if len(value) > MAX_CONFIG_BYTES:
            raise ConfigError(f"override {key}: the value is {len(value)} characters long, over the "
                              f"limit of {MAX_CONFIG_BYTES}")
        try:
            return _parse_yaml(value, tuple(key.split(".")))
        except ConfigError as exc:
            raise ConfigError(f"override {exc.problems[0]}") from None
        except (yaml.YAMLError, ValueError) as exc:
            raise ConfigError(f"override {key} = {format_value(value)}: not a valid YAML value "
                              f"({(str(exc).splitlines() or [type(exc).__name__])[0]})") from None
    problem = shape_problem(value, at=tuple(key.split(".")))
    if problem:
        raise ConfigError(f"override {problem}")
    return value


def _flatten_into(out: dict, key: str, value) -> None:
    """A mapping given for a whole section merges into it key by key."""
    section: type[BaseModel] | None = RunConfig
    for part in key.split("."):
        field = _fields_by_key(section).get(part) if section is not None else None
        section = _section_in(field.annotation) if field is not None else None
    if section is not None and isinstance(value, Mapping):
        fields = _fields_by_key(section)
        for sub, v in value.items():
            if sub not in fields:
                raise ConfigError(f"override {key}.{sub}: unknown key; allowed keys in {key}: "
                                  f"{', '.join(fields)}")
            _flatten_into(out, f"{key}.{sub}", v)
    else:
        out[key] = value


def _drop_replaced(data: dict, parsed: dict) -> None:
    """An override replaces whatever in the base sets the same quantity:
    integrator.steps drops a base t_end (and vice versa), initial.kind drops the
    base's options of another kind, model.<X> drops a base ensemble.grid.<X>."""
    def base_section(name):
        sec = data.get(name)
        return sec if isinstance(sec, dict) else None

    integ = base_section("integrator")
    for mine, other in (("steps", "t_end"), ("t_end", "steps")):
        if integ is not None and parsed.get(f"integrator.{mine}") is not None \
                and f"integrator.{other}" not in parsed:
            integ.pop(other, None)
    init = base_section("initial")
    if init is not None and isinstance(parsed.get("initial.kind"), str) \
            and parsed["initial.kind"] in INITIAL_OPTIONS:
        keep = INITIAL_OPTIONS[parsed["initial.kind"]]
        for opt in [o for opts in INITIAL_OPTIONS.values() for o in opts]:
            if opt not in keep and f"initial.{opt}" not in parsed:
                init.pop(opt, None)
    ens = base_section("ensemble")
    if ens is not None and isinstance(ens.get("grid"), dict):
        for key in _grid_keys():
            if f"model.{key}" in parsed and f"ensemble.grid.{key}" not in parsed:
                ens["grid"].pop(key, None)


def apply_overrides(data: dict, overrides: Mapping[str, Any]) -> dict:
    """``data`` (a dict of sections, changed in place) with dotted-key overrides applied."""
    lines = []
    parsed = {}
    for key, value in overrides.items():
        if not isinstance(key, str) or not key or any(not p for p in key.split(".")):
            lines.append(f"override {key!r}: must be a dotted key such as 'model.zeta'")
            continue
        problem = _override_target(key.split("."))
        if problem:
            lines.append(f"override {key}: {problem}")
            continue
        _flatten_into(parsed, key, parse_override_value(key, value))
    if lines:
        raise ConfigError(lines)
    _drop_replaced(data, parsed)
    for key, value in parsed.items():
        parts = key.split(".")
        node = data
        for part in parts[:-1]:
            if not isinstance(node.get(part), dict):
                node[part] = {}
            node = node[part]
        node[parts[-1]] = value
    return data
