"""Reading a config: YAML files, the shipped configs, dotted overrides, :func:`load_config`.

- YAML: a safe loader (libyaml's where PyYAML has it) that reads ``1e-4`` as a
  float (YAML 1.2) and refuses duplicate keys.
- Limits, checked before anything is built: a file of at most
  :data:`MAX_CONFIG_BYTES` (read no further), lists and mappings nested at most
  :data:`MAX_NESTING` deep, no value that contains itself, and YAML aliases (or
  objects shared within a dict) that add at most :data:`MAX_ALIAS_EXPANSION`
  values (an "alias bomb" of a few lines stands for billions). A file that holds
  no key at all (empty, only comments, ``null``, ``{}``) is refused too: it would
  silently run the paper's defaults (N = 3000, t_end = 3000).
- Shipped configs: ``quickstart``, ``paper/...`` in the package
  ``taichi_school.configs`` (or the ``configs/`` folder of a source checkout).
- Overrides: dotted keys to values (``{"model.zeta": "0.5"}``, as from
  ``--set model.zeta=0.5``); a string is parsed as a YAML value, and an override
  replaces whatever in the base sets the same quantity.
"""
from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..errors import ConfigError
from .schema import RunConfig

__all__ = ["load_config", "with_overrides", "list_shipped_configs", "shipped_config_text", "read_yaml_file",
           "configs_root"]

from .overrides import apply_overrides
from .yamlfile import EMPTY_CONFIG, _read_text, _yaml_load, read_yaml_file, shape_problem


# --------------------------------------------------------------------------- shipped configs

def configs_root():
    """The shipped configs: package ``taichi_school.configs`` (installed), or the
    top-level ``configs/`` folder of a source checkout."""
    import importlib.resources as resources
    try:
        return resources.files("taichi_school.configs")
    except ModuleNotFoundError:
        return Path(__file__).resolve().parents[2] / "configs"


#: The folder of the shipped configs that holds sweep files (not run configs: see
#: :mod:`taichi_school.sweep.spec`).
SWEEPS_FOLDER = "sweeps"


def list_shipped_configs() -> list[str]:
    """Names of the configs shipped in the package.

    Returns
    -------
    list of str
        Sorted, e.g. ``["paper/nu1_lambda9_zeta0.1", ..., "quickstart"]``; each is accepted by
        :func:`load_config` in place of a path (the sweep files in ``sweeps/`` are not configs:
        :func:`taichi_school.sweep.spec.list_shipped_sweeps`).
    """
    names = []

    def walk(node, prefix):
        for child in node.iterdir():
            if child.is_dir():
                if not child.name.startswith(("_", ".")) and prefix + child.name != SWEEPS_FOLDER:
                    walk(child, prefix + child.name + "/")
            elif child.name.endswith(".yaml"):
                names.append(prefix + child.name[: -len(".yaml")])
    root = configs_root()
    if root.is_dir():
        walk(root, "")
    return sorted(names)


def _shipped_node(name: str):
    stem = name[: -len(".yaml")] if name.endswith(".yaml") else name
    if stem not in list_shipped_configs():
        return None
    node = configs_root()
    parts = stem.split("/")
    for part in parts[:-1]:
        node = node / part
    return node / (parts[-1] + ".yaml")


def shipped_config_text(name: str) -> str:
    """The YAML text of a shipped config.

    Parameters
    ----------
    name : str
        A name of :func:`list_shipped_configs` (``"quickstart"``, ``"paper/..."``), with or
        without ``.yaml``.

    Returns
    -------
    str

    Raises
    ------
    ConfigError
        No shipped config has that name (the message lists them).
    """
    node = _shipped_node(name)
    if node is None:
        raise ConfigError(f"no shipped config named {name!r}; shipped configs: "
                          + ", ".join(list_shipped_configs()))
    return node.read_text(encoding="utf-8")


def _copy_mappings(value):
    """``value`` with every mapping in it copied (overrides change mappings only; the
    lists are read, never changed, so a huge one costs nothing here)."""
    if isinstance(value, Mapping):
        return {k: _copy_mappings(v) for k, v in value.items()}
    return value


def _read_source(source) -> tuple[dict, str, str | None]:
    """(data, default name, source label) for a path, shipped name or mapping."""
    if isinstance(source, RunConfig):
        return source.to_dict(), source.name or "config", None
    if isinstance(source, Mapping):
        problem = shape_problem(source)
        if problem:
            raise ConfigError(problem)
        return _copy_mappings(source), "config", None
    if not isinstance(source, (str, os.PathLike)):
        raise ConfigError(f"config source {source!r}: must be a path to a YAML file, the name of a "
                          "shipped config or a dict")
    path = Path(source).expanduser()
    if path.is_file():
        label, stem = str(source), path.stem
        text = _read_text(path, label)
    else:
        node = _shipped_node(os.fspath(source))
        if node is None:
            raise ConfigError(f"no such config file: {os.fspath(source)!r} (and no shipped config of that "
                              f"name); shipped configs: {', '.join(list_shipped_configs())}")
        label = f"shipped config {os.fspath(source)!r}"
        stem = Path(node.name).stem
        text = node.read_text(encoding="utf-8")
    data = _yaml_load(text, label)
    if data is None or (isinstance(data, Mapping) and not data):
        raise ConfigError(EMPTY_CONFIG, label)
    if not isinstance(data, Mapping):
        # Named by its kind only: the file may be anyone's (a system file), its text is not echoed.
        raise ConfigError(f"not a YAML config: it holds {_kind_of(data)}; a config file must hold "
                          "a mapping of sections (model, box, ...)", label)
    return dict(data), stem, label


def _kind_of(value) -> str:
    """What a YAML document that is not a mapping is, in words (not its content)."""
    if isinstance(value, str):
        return "plain text (one YAML string)"
    if isinstance(value, (list, tuple)):
        return f"a list of {len(value)} item{'s' if len(value) != 1 else ''}"
    return f"a single value (a YAML {type(value).__name__})"


# --------------------------------------------------------------------------- loading

def load_config(source, overrides: Mapping[str, Any] | None = None) -> RunConfig:
    """Read, override and validate a run config.

    Parameters
    ----------
    source : str, pathlib.Path, dict or RunConfig
        A path to a YAML file, the name of a shipped config (``"quickstart"``,
        ``"paper/nu3_lambda9_zeta0.5"``, with or without ``.yaml``, see
        :func:`list_shipped_configs`), a dict of sections, or a RunConfig. An existing file
        wins over a shipped name. ``name`` defaults to the file stem (``"config"`` for a dict).
    overrides : mapping of str to object, optional
        Dotted keys to values, e.g. ``{"model.zeta": 0.5, "box.L": [40, 40, 50]}``; a string
        value is parsed as YAML (``"0.5"`` -> 0.5, ``"[1,2]"`` -> [1, 2]), as from the command
        line's ``--set key=value``. An override replaces whatever in the base sets the same
        quantity: ``integrator.steps`` drops the base's ``t_end`` (and vice versa),
        ``initial.kind`` drops options of the base's other kind, ``model.zeta`` drops a base
        ``ensemble.grid.zeta`` (same for every control parameter, see :mod:`.ensemble`).

    Returns
    -------
    RunConfig
        The validated, immutable config.

    Raises
    ------
    ConfigError
        Every mistake, one line each, naming the file when there is one.
    """
    data, default_name, label = _read_source(source)
    if overrides:
        data = apply_overrides(data, overrides)
    if data.get("name") is None:
        data["name"] = default_name
    try:
        return RunConfig.model_validate(data)
    except ConfigError as exc:
        raise ConfigError(exc.problems, label) from None


def with_overrides(cfg: RunConfig, overrides: Mapping[str, Any]) -> RunConfig:
    """A validated copy of a config with overrides applied, as by :func:`load_config`.

    Parameters
    ----------
    cfg : RunConfig
        The config; it is immutable and stays as it is.
    overrides : mapping of str to object
        Dotted keys to values (see :func:`load_config`).

    Returns
    -------
    RunConfig

    Raises
    ------
    ConfigError
        Every mistake, one line each.
    """
    return load_config(cfg.to_dict(), overrides)
