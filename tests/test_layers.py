"""The package's structure: a one-way import graph, no hidden imports, no private names across modules.

Parsed with ``ast`` (nothing is imported), so the checks hold for every module, also those a
test run would not import.
"""

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "ssprisk"
ROOT_NAME = "ssprisk"
# The console entry point may import lazily (matplotlib only when a command draws).
LAZY_OK = {"ssprisk.cli"}
MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 80


def module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


MODULES = {module_name(p): p for p in sorted(PKG.rglob("*.py"))}


def is_package(name: str) -> bool:
    return MODULES[name].name == "__init__.py"


def resolve(current: str, node: ast.ImportFrom) -> str:
    """The absolute module named by a ``from ... import`` statement."""
    if node.level == 0:
        return node.module or ""
    base = current if is_package(current) else current.rpartition(".")[0]
    for _ in range(node.level - 1):
        base = base.rpartition(".")[0]
    return f"{base}.{node.module}" if node.module else base


def imports(name: str):
    """(target module, imported name or None, node, inside a function) of every import statement."""
    tree = ast.parse(MODULES[name].read_text(encoding="utf-8"))
    funcs = [n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)]
    nested = {id(n) for f in funcs for n in ast.walk(f) if n is not f}
    for node in ast.walk(tree):
        inside = id(node) in nested
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, None, node, inside
        elif isinstance(node, ast.ImportFrom):
            mod = resolve(name, node)
            for a in node.names:
                sub = f"{mod}.{a.name}"
                yield (sub, None, node, inside) if sub in MODULES else (mod, a.name, node, inside)


def internal_edges():
    edges = {}
    for name in MODULES:
        edges[name] = {t for t, _, _, _ in imports(name) if t in MODULES and t != name}
    return edges


def test_the_import_graph_is_acyclic():
    edges = internal_edges()
    state = {}

    def visit(n, path):
        state[n] = "open"
        for m in sorted(edges[n]):
            if state.get(m) == "open":
                cycle = [*path[path.index(m) :], m]
                pytest.fail("import cycle: " + " -> ".join(cycle))
            if m not in state:
                visit(m, [*path, m])
        state[n] = "done"

    for n in sorted(MODULES):
        if n not in state:
            visit(n, [n])


def test_the_layers_point_one_way():
    # a few of the documented layers, checked explicitly (the full order is in ssprisk/__init__.py)
    order = [
        "ssprisk.mdp",
        "ssprisk.risk",
        "ssprisk.operators",
        "ssprisk.graph",
        "ssprisk.wellposed",
        "ssprisk.evaluation",
        "ssprisk.certification",
        "ssprisk.bounds",
        "ssprisk.solvers",
        "ssprisk.dcp",
        "ssprisk.api",
        "ssprisk.experiments",
    ]
    edges = internal_edges()

    def layer(m):
        return next((i for i, o in enumerate(order) if m == o or m.startswith(o + ".")), None)

    for src, targets in edges.items():
        i = layer(src)
        for t in targets:
            j = layer(t)
            if i is not None and j is not None:
                assert j <= i, f"{src} (layer {order[i]}) imports {t} from a higher layer ({order[j]})"


@pytest.mark.parametrize("name", sorted(MODULES))
def test_no_imports_inside_functions(name):
    if name in LAZY_OK:
        return
    for target, _, node, inside in imports(name):
        if inside and (target == ROOT_NAME or target.startswith(ROOT_NAME + ".")):
            pytest.fail(f"{name}:{node.lineno} imports {target} inside a function")


@pytest.mark.parametrize("name", sorted(MODULES))
def test_no_private_names_across_modules(name):
    tree = ast.parse(MODULES[name].read_text(encoding="utf-8"))
    for target, imported, node, _ in imports(name):
        last = (imported or target.rpartition(".")[2]) or ""
        private = last.startswith("_") and not last.startswith("__")
        # a package's private submodules are its own business (none here)
        assert not private, f"{name}:{node.lineno} imports the private name {last!r} from {target}"
    # module.attribute with a private attribute, where module is an imported module
    aliases = {
        a.asname or a.name.partition(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names
    }
    aliases |= {
        a.asname or a.name
        for n in ast.walk(tree)
        if isinstance(n, ast.ImportFrom)
        for a in n.names
        if f"{resolve(name, n)}.{a.name}" in MODULES
    }
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases:
            attr = node.attr
            assert not (attr.startswith("_") and not attr.startswith("__")), (
                f"{name}:{node.lineno} uses the private name {node.value.id}.{attr}"
            )


def _code_lines(fn: ast.FunctionDef) -> int:
    body = fn.body
    if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
        if isinstance(body[0].value.value, str):
            body = body[1:]  # the docstring is documentation, not length
    if not body:
        return 0
    return body[-1].end_lineno - body[0].lineno + 1


@pytest.mark.parametrize("name", sorted(MODULES))
def test_module_and_function_sizes(name):
    text = MODULES[name].read_text(encoding="utf-8")
    assert text.count("\n") <= MAX_MODULE_LINES, f"{name} has {text.count(chr(10))} lines"
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            n = _code_lines(node)
            assert n <= MAX_FUNCTION_LINES, f"{name}.{node.name} has {n} lines of code"


def test_tests_import_no_private_names():
    for path in sorted(Path(__file__).parent.glob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith(ROOT_NAME):
                for a in node.names:
                    assert not a.name.startswith("_"), f"{path.name}:{node.lineno} imports {a.name}"
