"""The layout rules of the package, checked on its source with ``ast`` (nothing is imported).

(a) the layers: a module imports only its own package and the packages that
    :data:`ALLOWED` names for its package, which all lie lower in :data:`LAYERS`
    (lazy imports inside functions count), save the few modules :data:`EXCEPTIONS`
    names with a reason;
(b) no import cycle between the modules of ``taichi_school`` (``taichi_school/``
    and ``kernels/``, which installs as ``taichi_school.kernels``);
(c) only ``taichi_school/cli/`` talks to the user as a command: the text
    ``taichi-school: error`` and argparse parsers live there and nowhere else;
(d) no module of ``taichi_school/`` or ``kernels/`` is over :data:`MAX_LINES` lines
    unless :data:`LONG_MODULES` names it with a reason;
(e) kernels are pure: no Taichi field is allocated and ``ti.init`` is not called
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
#: Modules of taichi_school/ and kernels/ allowed over MAX_LINES: path relative to the
#: checkout -> reason.
LONG_MODULES: dict[str, str] = {}
#: Text only the command line may print.
CLI_ERROR = "taichi-school: error"
ARGPARSE_CALLS = {"ArgumentParser", "add_subparsers", "add_parser"}


# --------------------------------------------------------------------------- the layers
#
# A package is a folder of taichi_school/ (``analysis``, ``render``, ...), ``kernels``,
# or a module at the top of taichi_school/ (``errors``, ``observables``, ...); the
# package's own ``__init__`` is ``taichi_school``.

#: The layers, low to high: a package may import only packages of lower layers.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("errors", "files", "version", "kernels", "cameras"),  # leaves: import no other package
    ("engine",),
    ("config",),
    ("clusters",),
    ("observables",),  # one step with clusters; the order parameters use the cluster search
    ("runfolder",),    # the run-folder format: file names, run.json, the HDF5 and GSD readers
    ("analysis",),
    ("render",),
    ("writers",),
    ("run",),
    ("sweep",),
    ("reproduce",),
    ("cli",),
    ("__main__", PACKAGE),  # the command and the package's own __init__
)

LEAVES = frozenset(LAYERS[0])
_MODEL = LEAVES | {"engine", "config", "clusters", "observables"}
#: What reads, measures and draws a run folder.
_READERS = _MODEL | {"runfolder", "analysis", "render"}

#: Package -> the other packages its modules may import. Above the writers, folders
#: are read through runfolder: sweep, reproduce and cli import neither the writers nor
#: (but for executing a run) run/.
ALLOWED: dict[str, frozenset] = {
    **{leaf: frozenset() for leaf in LEAVES},
    "engine": LEAVES,
    "config": LEAVES | {"engine"},
    "clusters": LEAVES | {"engine", "config"},
    "observables": LEAVES | {"engine", "config", "clusters"},
    "runfolder": LEAVES | {"engine", "config"},
    "analysis": _MODEL | {"runfolder"},
    "render": _MODEL | {"runfolder", "analysis"},
    "writers": _READERS,
    "run": _READERS | {"writers"},
    "sweep": _READERS,  # run/ only where EXCEPTIONS says
    "reproduce": _READERS | {"sweep"},
    "cli": _READERS | {"run", "sweep", "reproduce"},  # run/: ``taichi-school run`` runs one
    "__main__": _READERS | {"run", "sweep", "reproduce", "cli"},  # run/: the early signals
    PACKAGE: _READERS | {"writers", "run", "sweep", "reproduce", "cli"},
}

#: (module, package) -> why that one module may import a package its own may not.
EXCEPTIONS: dict[tuple[str, str], str] = {
    # A sweep job executes its run: the worker is the one module of sweep that calls the
    # run loop; the rest of sweep reads job folders through runfolder.
    ("taichi_school.sweep.worker", "run"): "a sweep job executes its run through the run loop",
}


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


def import_sites(module: str, path: Path, known) -> set[tuple[str, int]]:
    """(module of the package, line) of every import in ``module``'s file, at module
    level or in functions. ``from pkg import name`` is an edge to ``pkg.name`` when that
    is a module, else to ``pkg``; ``module`` itself is no edge."""
    sites = set()
    for node in ast.walk(tree(path)):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name == PACKAGE or alias.name.startswith(PACKAGE + "."):
                    sites.add((_known(alias.name, known), node.lineno))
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
                sites.add((sub if sub in known else _known(pkg, known), node.lineno))
    return {(t, line) for t, line in sites if t and t != module}


def _parents(module: str) -> set[str]:
    return {module.rsplit(".", k)[0] for k in range(1, module.count(".") + 1)}


def import_edges(module: str, path: Path, known) -> set[str]:
    """Modules of the package that ``module`` imports (:func:`import_sites`), but for the
    packages enclosing ``module`` (Python imports them before the module anyway)."""
    parents = _parents(module)
    return {t for t, _ in import_sites(module, path, known) if t not in parents}


def import_graph() -> dict[str, set[str]]:
    known = modules()
    return {m: import_edges(m, p, known) for m, p in known.items()}


def package_of(module: str) -> str:
    """The package of the layer table a module belongs to (see :data:`LAYERS`)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def layer_violations(sites: dict, allowed: dict, exceptions: dict, where) -> list[str]:
    """Every import of ``sites`` (module -> (imported module, line) pairs) that
    ``allowed`` (package -> packages it may import) and ``exceptions`` ((module,
    package) -> reason) do not allow, as ``<where(module)>:<line>: ...`` lines. A module
    of a package the table does not name is one too: a new package needs its layer.

    The root package enclosing every module counts as an import where a module imports
    a name from it (it loads the whole package); a package's own ``__init__`` does not."""
    bad = []
    for module in sorted(sites):
        src = package_of(module)
        if src not in allowed:
            bad.append(f"{where(module)}: {module}: its package {src!r} is in no layer "
                       "(add it to LAYERS and ALLOWED)")
            continue
        parents = _parents(module) - {PACKAGE}
        for target, line in sorted(sites[module], key=lambda s: (s[1], s[0])):
            dst = package_of(target)
            if dst == src or target in parents:
                continue
            if dst in allowed[src] or (module, dst) in exceptions:
                continue
            may = ", ".join(sorted(allowed[src])) or "no other package"
            bad.append(f"{where(module)}:{line}: {module} imports {target}: {src} may not "
                       f"import {dst} ({src} may import: {may})")
    return bad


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

def test_packages_import_only_lower_layers():
    known = modules()
    sites = {m: import_sites(m, p, known) for m, p in known.items()}
    # Not vacuous: the worker's import of the run loop inside run_job is seen, and so is
    # the analysis reading folders through the run-folder layer.
    assert any(t == "taichi_school.run.loop" for t, _ in sites["taichi_school.sweep.worker"])
    assert any(package_of(t) == "runfolder" for t, _ in sites["taichi_school.analysis.rundata"])
    bad = layer_violations(sites, ALLOWED, EXCEPTIONS, lambda m: rel(known[m]))
    for line in bad:
        print(line)
    assert not bad, "imports the layer table does not allow:\n" + "\n".join(bad)


def test_the_layer_table_points_down():
    layer = {name: i for i, names in enumerate(LAYERS) for name in names}
    assert len(layer) == sum(len(names) for names in LAYERS), "a package in two layers"
    assert set(ALLOWED) == set(layer), set(ALLOWED) ^ set(layer)
    for src, targets in ALLOWED.items():
        up = sorted(t for t in targets if layer.get(t, len(LAYERS)) >= layer[src])
        assert not up, f"ALLOWED lets {src} import {up}, not below it in LAYERS"
    known = modules()
    packages = {package_of(m) for m in known}
    assert packages == set(layer), f"LAYERS names {set(layer) - packages} (no such package) " \
                                   f"and misses {packages - set(layer)}"
    for (module, dst), reason in EXCEPTIONS.items():
        assert module in known, f"EXCEPTIONS names {module}, which does not exist"
        assert reason.strip(), f"EXCEPTIONS[{(module, dst)!r}] gives no reason"
        assert layer[dst] < layer[package_of(module)], f"EXCEPTIONS lets {module} import {dst} upwards"
        assert any(package_of(t) == dst for t, _ in import_sites(module, known[module], known)), \
            f"EXCEPTIONS lets {module} import {dst}, which it no longer does: remove the entry"


def test_layer_checker_on_a_toy_graph(tmp_path):
    allowed = {"low": frozenset(), "mid": frozenset({"low"}), "high": frozenset({"low", "mid"}),
               PACKAGE: frozenset({"low", "mid", "high"})}
    sites = {
        "taichi_school.low.a": {("taichi_school.mid.b", 7), ("taichi_school.low.c", 8),
                                ("taichi_school.low", 9)},
        "taichi_school.mid.b": {("taichi_school.low.a", 3), ("taichi_school", 4)},
        "taichi_school.high": {("taichi_school.mid.b", 1)},
        "taichi_school": {("taichi_school.high", 2)},
        "taichi_school.odd.x": set(),
    }
    where = lambda m: m.replace(".", "/") + ".py"  # noqa: E731
    assert layer_violations(sites, allowed, {}, where) == [
        "taichi_school/low/a.py:7: taichi_school.low.a imports taichi_school.mid.b: low may not "
        "import mid (low may import: no other package)",
        "taichi_school/mid/b.py:4: taichi_school.mid.b imports taichi_school: mid may not import "
        "taichi_school (mid may import: low)",
        "taichi_school/odd/x.py: taichi_school.odd.x: its package 'odd' is in no layer (add it to "
        "LAYERS and ALLOWED)",
    ]
    # An exception lets its one module through, and no other.
    exceptions = {("taichi_school.low.a", "mid"): "why"}
    one = {"taichi_school.low.a": {("taichi_school.mid.b", 7)},
           "taichi_school.low.z": {("taichi_school.mid.b", 5)}}
    assert [line.split(":")[0] for line in layer_violations(one, allowed, exceptions, where)] == \
        ["taichi_school/low/z.py"]
    # import_sites sees a lazy import inside a function, with its line.
    src = tmp_path / "toy.py"
    src.write_text("import os\n\n\ndef f():\n    from ..render import camera\n    return camera\n",
                   encoding="utf-8")
    known = {"taichi_school.engine.toy": src, "taichi_school.render": src,
             "taichi_school.render.camera": src}
    found = import_sites("taichi_school.engine.toy", src, known)
    assert found == {("taichi_school.render.camera", 5)}
    assert layer_violations({"taichi_school.engine.toy": found}, ALLOWED, EXCEPTIONS, where) == [
        "taichi_school/engine/toy.py:5: taichi_school.engine.toy imports taichi_school.render.camera: "
        "engine may not import render (engine may import: cameras, errors, files, kernels, version)"]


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
