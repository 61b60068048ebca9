"""Config messages: pydantic's validation errors as one line per mistake.

Every line names the dotted key, the bad value and what is allowed, e.g.::

    model.N_u = 0: must be an integer >= 1 and <= 16 (the compiled maximum)
    model.foo: unknown key; allowed keys: N, N_u, lambda, zeta, ...

:data:`MESSAGES` maps each error type the schema can raise to the template of its
line. "What is allowed" (``{expected}``) is not written per field: it is read off
the field's JSON schema (:func:`describe`), i.e. off the pydantic constraints
declared in :mod:`.schema` (``ge``, ``le``, list lengths, ``Literal`` choices,
``Optional``), plus two keys a field may add with ``json_schema_extra``:
``note`` (appended, e.g. "(the compiled maximum)") and ``expected`` (the whole
text, where the wording is special). Errors inside a field (an element of a
list, a branch of a union) are reported once, for the whole field.

Values are rendered short and cheaply (:func:`format_value`), whatever their size.
This module imports nothing of the schema: the model class is passed in.
"""
from __future__ import annotations

import functools
from collections.abc import Mapping
from collections.abc import Set as AbstractSet
from dataclasses import dataclass
from dataclasses import field as dataclass_field
from typing import Any

from pydantic_core import PydanticCustomError

from ..errors import ConfigError

__all__ = ["MESSAGES", "problem_lines", "format_value", "describe", "fail"]

_MUST_BE = "{subject}: must be {expected}"

#: pydantic error type -> template of its message line. ``{subject}`` is
#: ``key = value``, ``{expected}`` the field's description (:func:`describe`).
MESSAGES: dict[str, str] = {
    # the value has the wrong type, or breaks a declared constraint: say what the field takes
    **dict.fromkeys((
        "int_type", "int_parsing", "int_from_float", "int_parsing_size",
        "float_type", "float_parsing", "finite_number",
        "greater_than", "greater_than_equal", "less_than", "less_than_equal", "multiple_of",
        "list_type", "too_short", "too_long",
        "string_type", "string_too_short", "literal_error",
        "model_type", "model_attributes_type", "dict_type",
        # rules that only a validator of :mod:`.schema` can check, stated in the field's description
        "all_zero", "not_increasing", "run_name", "odd_size",
    ), _MUST_BE),
    "extra_forbidden": "{key}: unknown key{allowed}",
    "missing": "{key}: is required",
    # a cross-field check of :mod:`.schema`: complete lines already
    "config": "{message}",
    # a ValueError raised by a validator
    "value_error": "{subject}: {reason}",
}


def fail(lines) -> None:
    """Raise pydantic's custom error carrying complete, key-naming message lines."""
    if isinstance(lines, str):
        lines = [lines]
    raise PydanticCustomError("config", "{message}", {"message": "\n".join(lines)})


# --------------------------------------------------------------------------- values

_MAX_DEPTH = 24


def format_value(value: Any, limit: int = 80, _depth: int = 0) -> str:
    """A short rendering of a user value (YAML-like, strings quoted), at most
    ``limit`` characters; a long list, set or mapping is rendered only as far as shown
    and at most ``_MAX_DEPTH`` levels deep, so the cost is bounded whatever the size."""
    if isinstance(value, (str, bytes, bytearray)):
        text = repr(value if len(value) <= 4 * limit else value[: 4 * limit])
    elif isinstance(value, bool) or value is None:
        text = {True: "true", False: "false", None: "null"}[value]
    elif isinstance(value, (list, tuple, Mapping, AbstractSet)):
        text = _format_container(value, limit, _depth)
    elif isinstance(value, int) and value.bit_length() > 4 * limit:
        text = f"<an integer of {value.bit_length()} bits>"
    else:
        text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _format_container(value, limit: int, depth: int) -> str:
    mapping = isinstance(value, Mapping)
    opening, closing = ("{", "}") if mapping or isinstance(value, AbstractSet) else ("[", "]")
    if depth >= _MAX_DEPTH:
        return opening + "..." + closing
    text = opening
    for i, item in enumerate(value.items() if mapping else value):
        if i:
            text += ", "
        if mapping:
            key = item[0] if isinstance(item[0], str) else format_value(item[0], limit, depth + 1)
            text += f"{key[: 4 * limit]}: {format_value(item[1], limit, depth + 1)}"
        else:
            text += format_value(item, limit, depth + 1)
        if len(text) > limit:  # the rest is cut off anyway
            return text
    return text + closing


# --------------------------------------------------------------------------- the schema

@functools.cache
def _json_schema(root: type) -> dict:
    return root.model_json_schema(by_alias=True)


def _resolve(node: dict, defs: dict) -> dict:
    while "$ref" in node:
        node = {**defs[node["$ref"].rsplit("/", 1)[-1]], **{k: v for k, v in node.items() if k != "$ref"}}
    return node


def _section(node: dict, defs: dict) -> dict | None:
    """The mapping (section) schema of ``node``, or of its mapping branch; else None."""
    node = _resolve(node, defs)
    if "properties" in node:
        return node
    for option in node.get("anyOf", ()):
        found = _section(option, defs)
        if found is not None:
            return found
    return None


def _walk(root: type, loc) -> tuple[list[str], dict, dict]:
    """(key parts of the field holding ``loc``, its schema, the $defs)."""
    schema = _json_schema(root)
    defs = schema.get("$defs", {})
    node, parts = schema, []
    for part in loc:
        section = _section(node, defs)
        if section is None or not isinstance(part, str) or part not in section["properties"]:
            break
        node = section["properties"][part]
        parts.append(part)
    return parts, node, defs


def allowed_keys(root: type, parts) -> list[str] | None:
    """The keys of the section at the dotted ``parts``, or None if that is not a section."""
    found, node, defs = _walk(root, parts)
    section = _section(node, defs) if len(found) == len(parts) else None
    return None if section is None else list(section["properties"])


def _bounds(node: dict) -> str:
    parts = []
    for key, sign in (("exclusiveMinimum", ">"), ("minimum", ">="), ("exclusiveMaximum", "<"), ("maximum", "<=")):
        if key in node:
            parts.append(f"{sign} {node[key]:g}")
    return " " + " and ".join(parts) if parts else ""


def _with_note(text: str, node: dict) -> str:
    note = node.get("note")
    if not note:
        return text
    return text + (note if note.startswith(",") else " " + note)


def _plural(node: dict, defs: dict) -> str:
    node = _resolve(node, defs)
    kind = node.get("type")
    if kind == "integer":
        word = "even integers" if node.get("multipleOf") == 2 else "integers"
    elif kind == "number":
        word = "numbers"
    else:
        word = "values"
    return word + _bounds(node)


def describe(node: dict, defs: dict, error_types=frozenset()) -> str:
    """What a field takes, in words, from its JSON schema: ``"an integer >= 1"``,
    ``"a list of 3 numbers > 0"``, ``"one of 'cpu', 'cuda'"``, ``"a number > 0 or null"``."""
    node = _resolve(node, defs)
    if "expected" in node:
        return node["expected"]
    if node.get("per_replica"):
        one = describe(node["anyOf"][0], defs)
        many = "a non-empty list" if "too_short" in error_types else "a list"
        return f"{_with_note(one, node)} or {many} of them (one per replica)"
    nullable = False
    if "anyOf" in node:
        options = [o for o in node["anyOf"] if o.get("type") != "null"]
        nullable = len(options) < len(node["anyOf"])
        text = " or ".join(describe(o, defs) for o in options)
    elif "enum" in node:
        text = "one of " + ", ".join(repr(c) for c in node["enum"])
    elif "properties" in node:
        text = "a mapping of keys to values (a section)"
    elif node.get("type") == "array":
        n_min, n_max = node.get("minItems"), node.get("maxItems")
        size = (f"a list of {n_min} " if n_min is not None and n_min == n_max
                else "a non-empty list of " if n_min == 1 and n_max is None else "a list of ")
        text = size + _plural(node.get("items", {}), defs)
    elif node.get("type") == "integer":
        text = ("an even integer" if node.get("multipleOf") == 2 else "an integer") + _bounds(node)
    elif node.get("type") == "number":
        text = "a number" + _bounds(node)
    elif node.get("type") == "string":
        text = "a string"
    else:
        text = "a valid value"
    return _with_note(text, node) + (" or null" if nullable else "")


# --------------------------------------------------------------------------- errors -> lines

def _dotted(loc) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else ("." if out else "") + str(part)
    return out


def _raw_value(data, parts, fallback):
    """The user's value at ``parts`` of the input (the whole field, not one element)."""
    node = data
    for part in parts:
        if not isinstance(node, Mapping) or part not in node:
            return fallback
        node = node[part]
    return node


@dataclass
class _FieldProblem:
    """The errors of one field, reported as one line."""

    template: str | None
    key: str
    schema: dict
    defs: dict
    value: Any
    error: dict
    kinds: set = dataclass_field(default_factory=set)

    def line(self) -> str:
        subject = f"{self.key} = {format_value(self.value)}" if self.key else format_value(self.value)
        if self.template == _MUST_BE:
            return _MUST_BE.format(subject=subject, expected=describe(self.schema, self.defs, frozenset(self.kinds)))
        if self.template is not None:  # a ValueError of a validator
            reason = (self.error.get("ctx") or {}).get("error", self.error["msg"])
            return self.template.format(subject=subject, reason=reason)
        return f"{subject}: {self.error['msg']}"  # an error type missing from MESSAGES


def problem_lines(exc, data, root: type) -> list[str]:
    """One message line per mistake of a pydantic ``ValidationError`` raised while
    validating ``data`` (the input) against the model class ``root``."""
    entries: list = []  # message lines and _FieldProblems, in pydantic's order
    by_key: dict[str, _FieldProblem] = {}
    for err in exc.errors(include_url=False):
        kind, loc, ctx = err["type"], err["loc"], err.get("ctx") or {}
        template = MESSAGES.get(kind)
        if kind == "value_error" and isinstance(ctx.get("error"), ConfigError):
            entries.extend(ctx["error"].problems)  # from RunConfig.__init__ inside model_validate
        elif kind == "config":
            entries.extend(template.format(message=ctx["message"]).split("\n"))
        elif kind in ("extra_forbidden", "missing"):
            keys = allowed_keys(root, loc[:-1]) if kind == "extra_forbidden" else None
            allowed = f"; allowed keys: {', '.join(keys)}" if keys is not None else ""
            entries.append(template.format(key=_dotted(loc), allowed=allowed))
        else:
            parts, schema, defs = _walk(root, loc)
            whole_field = template == _MUST_BE
            key = ".".join(parts) if whole_field else _dotted(loc)
            if key not in by_key:
                value = _raw_value(data, parts, err.get("input")) if whole_field else err.get("input")
                by_key[key] = _FieldProblem(template, key, schema, defs, value, err)
                entries.append(by_key[key])
            by_key[key].kinds.add(kind)
    return [e if isinstance(e, str) else e.line() for e in entries]
