"""The layout rules of the package, checked on its source with ``ast`` (nothing is imported).

(a) no import cycle between the modules of ``taichi_school`` (``taichi_school/``
    and ``kernels/``, which installs as ``taichi_school.kernels``);
(b) only ``taichi_school/cli/`` talks to the user as a command: the text
    ``taichi-school: error`` and argparse parsers live there and nowhere else;
(c) no module of ``taichi_school/`` is over :data:`MAX_LINES` lines unless
    :data:`LONG_MODULES` names it with a reason;
(d) kernels are pure: no Taichi field is allocated and ``ti.init`` is not called
    at module level in ``kernels/``, and ``ti.init`` is called only by
    ``taichi_school/engine/backend.py``.
"""
from __future__ import annotations

import ast
from functools import lru_cache
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: Package directory -> dotted name it installs as (pyproject.toml [tool.setuptools.package-dir]).
PACKAGE_DIRS = {"taichi_school": "taichi_school", "kernels": "taichi_school.kernels"}
PACKAGE = "taichi_school"
MAX_LINES = 500
#: Modules of taichi_school/ allowed over MAX_LINES: path relative to the checkout -> reason.
LONG_MODULES: dict[str, str] = {}
#: Text only the command line may print.
CLI_ERROR = "taichi-school: error"
ARGPARSE_CALLS = {"ArgumentParser", "add_subparsers", "add_parser"}


# --------------------------------------------------------------------------- the source

@lru_cache(maxsize=None)
def modules() -> dict[str, Path]:
    """Dotted module name -> file, for every .py of the package directories."""
    out = {}
    for directory, dotted in PACKAGE_DIRS.items():
        base = ROOT / directory
        for path in sorted(base.rglob("*.py")):
            rel = path.relative_to(base).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            out[".".join([dotted, *parts])] = path
    return out


@lru_cache(maxsize=None)
def tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(encoding="utf-8"), filename=str(path))


def rel(path: Path) -> str:
    return path.relative_to(ROOT).as_posix()


def _package_of(module: str, path: Path) -> str:
    """The package a relative import of ``module`` starts from."""
    return module if path.name == "__init__.py" else module.rpartition(".")[0]


def _known(name: str, known) -> str | None:
    """``name`` if it is a module of the package, else its nearest enclosing module."""
    while name and name not in known:
        name = name.rpartition(".")[0]
    return name or None


def import_edges(module: str, path: Path, known) -> set[str]:
    """Modules of the package that ``module`` imports, anywhere in the file (also in
    functions). ``from pkg import name`` is an edge to ``pkg.name`` when that is a
    module, else to ``pkg``; the packages enclosing ``module`` are no edge (Python
    imports them before the module anyway)."""
    targets = set()
    for node in ast.walk(tree(path)):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name == PACKAGE or alias.name.startswith(PACKAGE + "."):
                    targets.add(_known(alias.name, known))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = _package_of(module, path)
                for _ in range(node.level - 1):
                    base = base.rpartition(".")[0]
                pkg = ".".join(x for x in (base, node.module) if x)
            else:
                pkg = node.module or ""
            if not (pkg == PACKAGE or pkg.startswith(PACKAGE + ".")):
                continue
            for alias in node.names:
                sub = f"{pkg}.{alias.name}"
                targets.add(sub if sub in known else _known(pkg, known))
    parents = {module.rsplit(".", k)[0] for k in range(1, module.count(".") + 1)}
    return {t for t in targets if t and t != module and t not in parents}


def import_graph() -> dict[str, set[str]]:
    known = modules()
    return {m: import_edges(m, p, known) for m, p in known.items()}


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every cycle closed by a back edge of a depth-first search (each once, rotated to
    start at its smallest module), so an acyclic graph gives []."""
    state: dict[str, int] = {}  # 1 = on the DFS stack, 2 = done
    stack: list[str] = []
    found: dict[tuple, list[str]] = {}

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                cycle = stack[stack.index(nxt):]
                k = cycle.index(min(cycle))
                cycle = cycle[k:] + cycle[:k]
                found.setdefault(tuple(cycle), cycle)
            elif nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node)
    return sorted(found.values(), key=lambda c: (len(c), c))


def _docstrings(module: ast.Module) -> set[int]:
    out = set()
    for node in ast.walk(module):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) \
                    and isinstance(body[0].value.value, str):
                out.add(id(body[0].value))
    return out


def _dotted(node) -> str:
    parts = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if isinstance(node, ast.Name):
        parts.append(node.id)
    return ".".join(reversed(parts))


def _module_level(module: ast.Module):
    """Every node executed at import: the module body, not function or class bodies
    (class bodies run at import, so they count; methods do not)."""
    todo = list(module.body)
    while todo:
        node = todo.pop()
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            # Decorators and defaults run at import.
            todo.extend(getattr(node, "decorator_list", []))
            todo.extend(node.args.defaults + [d for d in node.args.kw_defaults if d is not None])
            continue
        yield node
        todo.extend(ast.iter_child_nodes(node))


def _is_taichi_allocation(call: ast.Call) -> str | None:
    name = _dotted(call.func)
    head, _, rest = name.partition(".")
    if head not in ("ti", "taichi") or not rest:
        return None
    last = rest.rsplit(".", 1)[-1]
    if last in ("field", "init", "ndarray") or rest.startswith("root"):
        return name
    return None


# --------------------------------------------------------------------------- the rules

def test_no_import_cycles():
    graph = import_graph()
    assert "taichi_school.kernels.step" in graph and "taichi_school.engine.simulation" in graph
    assert "taichi_school.kernels.step" in graph["taichi_school.engine.simulation"]
    cycles = find_cycles(graph)
    for cycle in cycles:
        print("import cycle: " + " -> ".join(cycle + cycle[:1]))
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c + c[:1]) for c in cycles)


def test_cycle_finder_and_edges_on_a_toy_graph():
    assert find_cycles({"a": {"b"}, "b": {"c"}, "c": set()}) == []
    assert find_cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == [["a", "b", "c"]]
    assert find_cycles({"b": {"a"}, "a": {"b", "a"}}) == [["a"], ["a", "b"]]


def test_only_the_cli_prints_errors_or_parses_arguments():
    bad = []
    for module, path in modules().items():
        if module.startswith("taichi_school.cli"):
            continue
        t = tree(path)
        docs = _docstrings(t)
        for node in ast.walk(t):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) \
                    and CLI_ERROR in node.value and id(node) not in docs:
                bad.append(f"{rel(path)}:{node.lineno}: prints {CLI_ERROR!r}")
            elif isinstance(node, (ast.Import, ast.ImportFrom)):
                names = [a.name for a in node.names] + [getattr(node, "module", None) or ""]
                if any(n == "argparse" or n.startswith("argparse.") for n in names):
                    bad.append(f"{rel(path)}:{node.lineno}: imports argparse")
            elif isinstance(node, ast.Call) and _dotted(node.func).rsplit(".", 1)[-1] in ARGPARSE_CALLS:
                bad.append(f"{rel(path)}:{node.lineno}: builds an argument parser")
    assert not bad, "\n".join(bad)


def test_no_overlong_modules():
    too_long = []
    for module, path in modules().items():
        if not rel(path).startswith("taichi_school/"):
            continue
        n = len(path.read_text(encoding="utf-8").splitlines())
        if n > MAX_LINES and rel(path) not in LONG_MODULES:
            too_long.append(f"{rel(path)}: {n} lines")
    for path, reason in LONG_MODULES.items():
        assert (ROOT / path).is_file(), f"LONG_MODULES names {path}, which does not exist"
        assert reason.strip(), f"LONG_MODULES[{path!r}] gives no reason"
    assert not too_long, (f"modules over {MAX_LINES} lines (split them, or list them in "
                          "LONG_MODULES with a reason):\n" + "\n".join(too_long))


def test_kernels_allocate_nothing_at_import():
    bad = []
    for module, path in modules().items():
        if not module.startswith("taichi_school.kernels"):
            continue
        for node in _module_level(tree(path)):
            if isinstance(node, ast.Call):
                name = _is_taichi_allocation(node)
                if name:
                    bad.append(f"{rel(path)}:{node.lineno}: {name}(...) at module level")
    assert not bad, "\n".join(bad)


def test_taichi_is_initialised_in_one_place():
    callers = []
    for module, path in modules().items():
        for node in ast.walk(tree(path)):
            if isinstance(node, ast.Call) and _dotted(node.func) in ("ti.init", "taichi.init"):
                callers.append(rel(path))
    assert sorted(set(callers)) == ["taichi_school/engine/backend.py"], callers
