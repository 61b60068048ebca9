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
import re
from collections.abc import Hashable, Mapping
from pathlib import Path
from typing import Any, get_args

import yaml
from pydantic import BaseModel

from ..errors import ConfigError
from .ensemble import control_parameters
from .messages import format_value
from .schema import INITIAL_OPTIONS, ModelConfig, RunConfig

__all__ = ["load_config", "with_overrides", "list_shipped_configs", "shipped_config_text", "read_yaml_file",
           "configs_root"]

#: Override keys whose string values are taken as they are (not parsed as YAML).
STRING_KEYS = {"name", "initial.kind", "initial.path", "backend.arch", "backend.precision"}
#: The largest config file (bytes) or override text (characters) read; a larger one is
#: refused before it is read or parsed.
MAX_CONFIG_BYTES = 1_000_000
#: How many values YAML aliases (or objects shared within a dict) may add to a config.
MAX_ALIAS_EXPANSION = 10_000
#: How deep lists and mappings may nest (the sections count as one level).
MAX_NESTING = 32
#: Why an empty config file is refused.
EMPTY_CONFIG = ("the config is empty: give at least one key (an empty file would run the paper's "
                "defaults, N = 3000 agents for t_end = 3000; to ask for them, write `model: {}`)")


# --------------------------------------------------------------------------- YAML

class _Loader(getattr(yaml, "CSafeLoader", yaml.SafeLoader)):
    """A safe loader (libyaml's, several times faster than PyYAML's own, where it is
    built in) that reads ``1e-4`` as a float (YAML 1.2; PyYAML's 1.1 rules need a dot)
    and refuses duplicate and unhashable keys."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+
                   |[-+]?\.[0-9_]+[eE][-+]?[0-9]+)$""", re.X),
    list("-+0123456789."))


def _construct_mapping(loader, node, deep=False):
    seen = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if not isinstance(key, Hashable):
            raise yaml.constructor.ConstructorError(
                None, None, f"a {type(key).__name__} cannot be a key", key_node.start_mark)
        if key in seen:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r}", key_node.start_mark)
        seen.add(key)
    return loader.construct_mapping(node, deep)


_Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


_LEAF_TYPES = frozenset((int, float, str, bool, type(None), yaml.ScalarNode))


def _containers(labelled, values) -> list:
    """The (label, child) pairs of ``labelled`` whose child is a list or mapping (a YAML
    collection node, or a list, tuple or mapping); one pass in C when all are values."""
    if _LEAF_TYPES.issuperset(map(type, values)):
        return []
    return [(label, child) for label, child in labelled
            if isinstance(child, (yaml.CollectionNode, list, tuple, Mapping))]


def _yaml_children(node):
    """(number of children, (label, child) pairs of those that are collections) of a
    composed YAML node, keys included; None for a scalar."""
    if isinstance(node, yaml.MappingNode):
        pairs = [pair for k, v in node.value
                 for pair in (("(a key)", k), (k.value if isinstance(k, yaml.ScalarNode) else "?", v))]
        return len(pairs), _containers(pairs, [child for _, child in pairs])
    if isinstance(node, yaml.SequenceNode):
        return len(node.value), _containers(enumerate(node.value), node.value)
    return None


def _dict_children(value):
    """The same for a list, tuple or mapping of a dict config; None for a value."""
    if isinstance(value, Mapping):
        return len(value), _containers(value.items(), value.values())
    if isinstance(value, (list, tuple)):
        return len(value), _containers(enumerate(value), value)
    return None


def _path(labels) -> str:
    out = ""
    for label in [part for lab in labels for part in (lab if isinstance(lab, tuple) else (lab,))]:
        out += f"[{label}]" if isinstance(label, int) else ("." if out else "") + str(label)[:80]
    return out or "the config"


def shape_problem(root, children=_dict_children, shared="shared objects", at=()) -> str | None:
    """None if ``root`` nests at most :data:`MAX_NESTING` deep, holds no value that
    contains itself and its ``shared`` parts (YAML aliases: one node reached twice) add
    at most :data:`MAX_ALIAS_EXPANSION` values; else the message line. Each shared part
    is measured once and then only counted, so a bomb is never expanded: the cost is
    that of the text. ``at``: the key parts of ``root`` in the config, for the message."""
    kids = children(root)
    if kids is None:
        return None
    sizes: dict[int, int] = {}     # id -> the number of values a finished collection stands for
    # [collection, its collection children, values so far (itself and its other children), label]
    stack = [[root, iter(kids[1]), 1 + kids[0] - len(kids[1]), at]]
    open_ids = {id(root)}
    extra = 0
    while stack:
        frame = stack[-1]
        for label, child in frame[1]:
            where = [f[3] for f in stack] + [label]
            if id(child) in sizes:    # reached again: what it stands for is added once more
                frame[2] += sizes[id(child)]
                extra += sizes[id(child)] - 1
                if extra > MAX_ALIAS_EXPANSION:
                    return (f"{_path(where)}: {shared} expand the config by more than "
                            f"{MAX_ALIAS_EXPANSION} values (an alias bomb?); write the values out")
                continue
            if id(child) in open_ids:
                return f"{_path(where)}: a value that contains itself"
            if len(stack) >= MAX_NESTING:
                return f"{_path(where)}: lists and mappings nested more than {MAX_NESTING} levels deep"
            count, grandkids = children(child)
            stack.append([child, iter(grandkids), 1 + count - len(grandkids), label])
            open_ids.add(id(child))
            break
        else:
            stack.pop()
            open_ids.discard(id(frame[0]))
            sizes[id(frame[0])] = frame[2]
            if stack:
                stack[-1][2] += frame[2]
    return None


def _parse_yaml(text: str, at=()):
    """The YAML document in ``text``, its shape checked (:func:`shape_problem`) before
    it is built: ConfigError (no source) if that is wrong; yaml.YAMLError or ValueError
    (an integer of over 4300 digits) if the text is not valid YAML."""
    loader = _Loader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        problem = shape_problem(node, _yaml_children, "YAML aliases", at)
        if problem:
            raise ConfigError(problem)
        return loader.construct_document(node)
    except RecursionError:  # PyYAML's own (pure Python) parser, on deep nesting
        raise yaml.YAMLError(f"lists and mappings nested more than {MAX_NESTING} levels deep") from None
    finally:
        loader.dispose()


def _yaml_load(text: str, source: str | None = None):
    try:
        return _parse_yaml(text)
    except ConfigError as exc:
        raise ConfigError(exc.problems, source) from None
    except (yaml.YAMLError, ValueError) as exc:
        for mark in (getattr(exc, "context_mark", None), getattr(exc, "problem_mark", None)):
            if isinstance(mark, yaml.error.Mark):  # line and column only, never the file's lines
                mark.buffer = None  # (libyaml's marks carry none)
        raise ConfigError(f"not valid YAML: {exc}".replace("\n", " "), source) from None


def _read_text(path: Path, label: str) -> str:
    """The text of a config file, refused unread if over :data:`MAX_CONFIG_BYTES`."""
    def too_big(size: int, at_least: str = "") -> ConfigError:
        return ConfigError(f"the file is {at_least}{size / 1e6:.1f} MB ({size} bytes), over the limit of "
                           f"{MAX_CONFIG_BYTES / 1e6:g} MB ({MAX_CONFIG_BYTES} bytes) for a config file")
    try:
        size = path.stat().st_size
        if size > MAX_CONFIG_BYTES:
            raise too_big(size)
        with path.open("rb") as f:
            raw = f.read(MAX_CONFIG_BYTES + 1)   # no further, should the file grow meanwhile
        if len(raw) > MAX_CONFIG_BYTES:
            raise too_big(len(raw), "at least ")
        return raw.decode("utf-8").replace("\r\n", "\n").replace("\r", "\n")  # as read_text() reads
    except ConfigError as exc:
        raise ConfigError(exc.problems, label) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot read {label}: {exc}") from None


def read_yaml_file(path) -> Any:
    """The data of a YAML file, read with the limits and the loader of configs (also for
    sweep files); :class:`ConfigError` naming the file when it cannot be read or parsed."""
    label = str(path)
    return _yaml_load(_read_text(Path(path), label), label)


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
    """Names of the configs shipped in the package, e.g. ``["paper/nu1_lambda9_zeta0.1",
    ..., "quickstart"]``; each is accepted by :func:`load_config` in place of a path
    (the sweep files in ``sweeps/`` are not configs: :func:`list_shipped_sweeps`)."""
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
    """The YAML text of a shipped config (``"quickstart"``, ``"paper/..."``)."""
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


# --------------------------------------------------------------------------- overrides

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


# --------------------------------------------------------------------------- loading

def load_config(source, overrides: Mapping[str, Any] | None = None) -> RunConfig:
    """Read, override and validate a run config.

    ``source``: a path to a YAML file (str or Path), the name of a shipped config
    (``"quickstart"``, ``"paper/nu3_lambda9_zeta0.5"``, with or without ``.yaml``,
    see :func:`list_shipped_configs`), a dict of sections, or a RunConfig. An
    existing file wins over a shipped name. ``name`` defaults to the file stem
    (``"config"`` for a dict).

    ``overrides``: dotted keys to values, e.g. ``{"model.zeta": 0.5, "box.L": [40, 40, 50]}``;
    a string value is parsed as YAML (``"0.5"`` -> 0.5, ``"[1,2]"`` -> [1, 2]), as
    from the command line's ``--set key=value``. An override replaces whatever in
    the base sets the same quantity: ``integrator.steps`` drops the base's
    ``t_end`` (and vice versa), ``initial.kind`` drops options of the base's
    other kind, ``model.zeta`` drops a base ``ensemble.grid.zeta`` (same for
    every control parameter, see :mod:`.ensemble`).

    Raises :class:`~taichi_school.errors.ConfigError` for every mistake, one line each.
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
    """A validated copy of ``cfg`` with dotted-key ``overrides`` applied, as by
    :func:`load_config` (``cfg`` itself is immutable and stays as it is)."""
    return load_config(cfg.to_dict(), overrides)
