"""Reading YAML safely: size, alias and nesting limits, duplicate keys refused, and
the shape checks (shared objects, cycles) that a config and a sweep file both need.
"""
from __future__ import annotations

import re
from collections.abc import Hashable, Mapping
from pathlib import Path
from typing import Any

import yaml

from ..errors import ConfigError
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
