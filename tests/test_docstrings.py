"""The public API has structured (numpydoc) docstrings.

The public API is every name in the ``__all__`` of the packages of :data:`PACKAGES` (for a
package without ``__all__``, the names its ``__init__`` imports; for a module without it, the
names it defines), and for a class its public methods and properties, its own and those of its
project base classes. Only what the project defines counts (third-party objects re-exported,
constants and submodules are skipped). Every such function, class, method and property

- has a docstring of its own;
- has a ``Parameters`` section when it takes parameters besides ``self``/``cls``; a class's
  constructor parameters are in its docstring or its ``__init__``'s (a dataclass may list them
  under ``Attributes``); a pydantic model's are its fields, each with a ``description`` (the one
  text of a config key, which the configuration table is generated from);
- has a ``Returns`` section (``Yields`` for a generator) when it returns a value: its return
  annotation is not None, or, without one, its body has a ``return <value>``. Properties and
  ``__init__`` are exempt.

The checker is tried on undocumented and documented examples too, so that it can fail.
"""
from __future__ import annotations

import ast
import dataclasses
import functools
import importlib
import inspect
import re
import textwrap
from pathlib import Path

import numpy as np
import pytest
from pydantic import BaseModel

PROJECT = "taichi_school"
PACKAGES = (
    "taichi_school", "taichi_school.run", "taichi_school.runfolder", "taichi_school.config",
    "taichi_school.engine", "taichi_school.observables", "taichi_school.clusters",
    "taichi_school.cameras", "taichi_school.sweep", "taichi_school.analysis", "taichi_school.render",
    "taichi_school.reproduce", "taichi_school.writers",
)
NO_RETURN = {None, type(None), "None", "NoReturn", "typing.NoReturn", "Never", "typing.Never"}


def _section(doc: str, *names: str) -> bool:
    """Whether the (cleaned) docstring has a numpydoc section headed by one of ``names``."""
    return any(re.search(rf"^[ \t]*{name}[ \t]*\n[ \t]*-{{3,}}[ \t]*$", doc, re.MULTILINE)
               for name in names)


def _own_doc(obj) -> str:
    """``obj``'s own docstring, cleaned ('' for none; :func:`inspect.getdoc` would inherit one)."""
    doc = obj.__dict__.get("__doc__") if inspect.isclass(obj) else getattr(obj, "__doc__", None)
    return inspect.cleandoc(doc) if isinstance(doc, str) else ""


def _in_project(obj) -> bool:
    """Whether the package (or, for the checker's own examples, this file) defines ``obj``."""
    module = getattr(obj, "__module__", None) or ""
    return module.split(".")[0] == PROJECT or module == __name__


def _function_node(func):
    """The ``ast`` node of ``func``'s definition, or None when its source cannot be read."""
    try:
        source = textwrap.dedent(inspect.getsource(func))
    except (OSError, TypeError):
        return None
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.name == func.__name__:
            return node
    return None


def _returns_value(func) -> bool:
    """Whether ``func`` returns a value: by its return annotation, else by a ``return <value>``
    in its own body (not in a nested function or class)."""
    annotation = inspect.signature(func).return_annotation
    if annotation is not inspect.Signature.empty:
        return annotation not in NO_RETURN
    node = _function_node(func)
    if node is None:
        return False
    todo = list(node.body)
    while todo:
        child = todo.pop()
        if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda, ast.ClassDef)):
            continue
        if isinstance(child, ast.Return) and child.value is not None and not (
                isinstance(child.value, ast.Constant) and child.value.value is None):
            return True
        todo.extend(ast.iter_child_nodes(child))
    return False


def _takes_parameters(func, method: bool) -> bool:
    params = list(inspect.signature(func).parameters.values())
    return len(params) > (1 if method and params else 0)


def function_problems(func, name: str, *, method: bool = False) -> list[str]:
    """What the docstring of the function or method ``func`` lacks, as ``"name: ..."`` lines."""
    func = inspect.unwrap(func)
    doc = _own_doc(func)
    if not doc:
        return [f"{name}: no docstring"]
    out = []
    if _takes_parameters(func, method) and not _section(doc, "Parameters"):
        out.append(f"{name}: no Parameters section")
    if func.__name__ != "__init__" and _returns_value(func):
        returns = ("Returns", "Yields") if inspect.isgeneratorfunction(func) else ("Returns",)
        if not _section(doc, *returns):
            out.append(f"{name}: no {returns[-1]} section")
    return out


def _is_namedtuple(cls) -> bool:
    return issubclass(cls, tuple) and hasattr(cls, "_fields") and "__new__" in vars(cls)


def _class_members(cls):
    """(name, attribute) of the public methods and properties of ``cls`` and its project bases."""
    seen = {}
    for base in cls.__mro__:
        if not _in_project(base):
            continue
        for key, value in vars(base).items():
            if not key.startswith("_") and key not in seen:
                seen[key] = value
    return seen.items()


def class_problems(cls, name: str) -> list[str]:
    """What the docstrings of ``cls``, its constructor and its public members lack."""
    doc = _own_doc(cls)
    out = [] if doc else [f"{name}: no docstring"]
    if issubclass(cls, BaseModel):
        out += [f"{name}.{field}: no description" for field, info in cls.model_fields.items()
                if not info.description]
    elif "__init__" in vars(cls) or _is_namedtuple(cls):
        init = inspect.unwrap(vars(cls)["__new__" if _is_namedtuple(cls) else "__init__"])
        fields = dataclasses.is_dataclass(cls) or _is_namedtuple(cls)
        sections = ("Parameters", "Attributes") if fields else ("Parameters",)
        if (doc and _takes_parameters(init, method=True) and not _section(doc, *sections)
                and not _section(_own_doc(init), "Parameters")):
            out.append(f"{name}: no Parameters section (constructor)")
    for key, value in _class_members(cls):
        member = f"{name}.{key}"
        if isinstance(value, (property, functools.cached_property)):
            getter = value.fget if isinstance(value, property) else value.func
            if not _own_doc(getter):
                out.append(f"{member}: no docstring")
        elif isinstance(value, (staticmethod, classmethod)):
            if _in_project(value.__func__):
                out += function_problems(value.__func__, member, method=isinstance(value, classmethod))
        elif inspect.isfunction(value) and _in_project(value):
            out += function_problems(value, member, method=True)
    return out


def public_names(module) -> list[str]:
    """The names of ``module``'s public API (see the module docstring)."""
    names = getattr(module, "__all__", None)
    if names is None:
        path = Path(module.__file__)
        tree = ast.parse(path.read_text(encoding="utf-8"))
        if path.name == "__init__.py":
            names = [alias.asname or alias.name for node in tree.body
                     if isinstance(node, ast.ImportFrom) and (node.level or (node.module or "")
                                                              .startswith(PROJECT))
                     for alias in node.names if alias.name != "*"]
        else:
            names = []
        names += [node.name for node in tree.body
                  if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef))]
    return [n for n in names if not n.startswith("_")]


def package_problems(package: str) -> list[str]:
    """Every docstring problem of the public API of ``package``."""
    module = importlib.import_module(package)
    out = []
    for attr in public_names(module):
        obj = getattr(module, attr)
        if not _in_project(obj):
            continue
        name = f"{package}.{attr}"
        if inspect.isclass(obj):
            out += class_problems(obj, name)
        elif inspect.isfunction(inspect.unwrap(obj)):
            out += function_problems(obj, name)
    return out


@pytest.mark.parametrize("package", PACKAGES)
def test_public_api_has_numpydoc_docstrings(package):
    problems = package_problems(package)
    assert not problems, f"{len(problems)} docstring problem(s):\n" + "\n".join(problems)


# --------------------------------------------------------------------------- the checker itself

def _undocumented(a, b):
    return a + b


def _no_sections(a, b) -> float:
    """Sum of a and b."""
    return a + b


def _documented(a, b) -> float:
    """Sum of a and b.

    Parameters
    ----------
    a, b : float
        The terms.

    Returns
    -------
    float
        a + b.
    """
    return a + b


def _side_effect(path):
    """Touch ``path``.

    Parameters
    ----------
    path : pathlib.Path
        The file.
    """
    if path is None:
        return None
    path.touch()


def _count(n):
    """Count to n.

    Parameters
    ----------
    n : int
        The end.

    Yields
    ------
    int
        0, 1, ..., n - 1.
    """
    yield from range(n)


class _Thing:
    """A thing."""

    def __init__(self, size):
        self.size = size

    @property
    def area(self):
        return self.size ** 2

    def scaled(self, k):
        """The size times ``k``."""
        if k:
            return self.size * k
        return None


class _Model(BaseModel):
    """A model."""

    a: int = 1
    b: int = 2


def test_the_checker_finds_missing_docstrings_and_sections():
    assert function_problems(_undocumented, "f") == ["f: no docstring"]
    assert function_problems(_no_sections, "f") == ["f: no Parameters section", "f: no Returns section"]
    assert sorted(class_problems(_Thing, "T")) == [
        "T.area: no docstring", "T.scaled: no Parameters section", "T.scaled: no Returns section",
        "T: no Parameters section (constructor)"]
    assert class_problems(_Model, "M") == ["M.a: no description", "M.b: no description"]


def test_the_checker_passes_documented_code():
    assert function_problems(_documented, "f") == []
    assert function_problems(_side_effect, "f") == []  # returns no value: no Returns needed
    assert function_problems(_count, "f") == []


def test_the_api_walk_sees_lazy_and_reexported_names():
    """The root package's names load on first use, and re-exports from elsewhere in the package
    count where they are exported."""
    assert {"load_config", "Simulation"} <= set(public_names(importlib.import_module(PROJECT)))
    observables = importlib.import_module("taichi_school.observables")
    assert "minimum_image" in public_names(observables)
    assert _in_project(observables.minimum_image) and not _in_project(np.mean)
