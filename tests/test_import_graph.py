"""The import graph of the whole package (issue 23): no import cycle between modules, and no import
from a lower layer to a higher one, the edges (store, logs) imported only by the command line and the
onboard runner. Imports inside functions count: they are edges all the same."""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "payloadctl"


def imports_of(path: Path) -> set:
    """Every payloadctl module `path` imports, anywhere in the file (dotted names)."""
    module = ".".join(path.relative_to(PACKAGE.parent).with_suffix("").parts).removesuffix(".__init__")
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    found = set()
    tree = ast.parse(path.read_text())
    for block in ast.walk(tree):  # imports for type checkers only are no edge at run time
        if isinstance(block, ast.If) and getattr(block.test, "id", None) == "TYPE_CHECKING":
            block.body = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            base = package.split(".")
            base = base[:len(base) - (node.level - 1)] if node.level else []
            name = ".".join(base + ([node.module] if node.module else []))
            if name.startswith("payloadctl"):  # `from pkg import mod` imports mod; `from mod import f`, mod
                found.update(f"{name}.{a.name}" if (PACKAGE.parent / f"{name}.{a.name}".replace(".", "/")).with_suffix(".py").is_file()
                             else name for a in node.names)
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("payloadctl"))
    return found


def graph() -> dict:
    modules = {".".join(p.relative_to(PACKAGE.parent).with_suffix("").parts).removesuffix(".__init__"): p
               for p in PACKAGE.rglob("*.py")}
    return {m: {i for i in imports_of(p) if i in modules and i != m} for m, p in modules.items()}


#: module prefix -> layer (the longest prefix wins): a module imports only from its own layer or lower
LAYERS = {
    "payloadctl": 0,  # the package itself (__version__, lazy names)
    "payloadctl.errors": 0, "payloadctl.constants": 0, "payloadctl.px4_modes": 0,
    "payloadctl.linear": 1, "payloadctl.numerics": 1, "payloadctl.smoothing": 1, "payloadctl.geometry": 1,
    "payloadctl.table": 1, "payloadctl.battery": 1, "payloadctl.canonical": 1,
    # value types the edges read and write: the vehicle profile, its limits, the controller document,
    # a velocity schedule
    "payloadctl.profile": 2, "payloadctl.control.limits": 2, "payloadctl.control.document": 2,
    "payloadctl.sim.schedule": 2,
    "payloadctl.store": 3, "payloadctl.logs": 3,  # the edges: files in and out
    "payloadctl.models": 4, "payloadctl.whitebox": 4,
    "payloadctl.control": 5, "payloadctl.sim": 5, "payloadctl.plotting": 5,
    "payloadctl.report": 6, "payloadctl.runner": 6, "payloadctl.files": 6,
    "payloadctl.cli": 7, "payloadctl.__main__": 7,
}
#: the edges, and the only layers above them that may import them (the core never reads a file)
EDGES = ("payloadctl.store", "payloadctl.logs")
EDGE_USERS = ("payloadctl.cli", "payloadctl.__main__", "payloadctl.runner", "payloadctl.files")


def layer(module: str) -> int:
    prefix = max((p for p in LAYERS if module == p or module.startswith(p + ".")), key=len)
    return LAYERS[prefix]


def test_every_module_has_a_layer():
    """A new top-level module or package is placed in LAYERS on purpose, not by the package's default."""
    loose = [m for m in graph() if m != "payloadctl" and layer(m) == 0
             and not any(m == p or m.startswith(p + ".") for p in LAYERS if p != "payloadctl")]
    assert not loose, loose


def up_layer_imports(g: dict) -> set:
    """(importer, imported) pairs against the layer rules."""
    bad = set()
    for module, targets in g.items():
        for target in targets:
            if target.startswith(EDGES) and not module.startswith(EDGES + EDGE_USERS):
                bad.add((module, target))  # the core reads no file
            elif module.startswith(EDGES) and not target.startswith(EDGES) and layer(target) > layer(module):
                bad.add((module, target))  # an edge imports only types and what is below them
            elif not target.startswith(EDGES) and layer(target) > layer(module):
                bad.add((module, target))
    return bad


def import_cycles(g: dict) -> list:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(g.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = set()
            while not component or v not in component:
                component.add(stack.pop())
            on_stack.difference_update(component)
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(g):
        if v not in index:
            visit(v)
    return found


def test_no_import_runs_up_a_layer():
    bad = up_layer_imports(graph())
    assert not bad, sorted(bad)


def test_no_import_cycle():
    cycles = import_cycles(graph())
    assert not cycles, cycles


def test_the_rules_catch_what_they_forbid():
    """Each rule fires on a made-up edge: a cycle, the core reading a file, an edge importing design."""
    g = {"payloadctl.linear": {"payloadctl.control.mpc"}, "payloadctl.control.mpc": {"payloadctl.linear"},
         "payloadctl.sim.plant": {"payloadctl.store.flight"}, "payloadctl.store.flight": {"payloadctl.sim.plant"},
         "payloadctl.runner": {"payloadctl.store.controller"}, "payloadctl.store.controller": {"payloadctl.profile"}}
    assert up_layer_imports(g) == {("payloadctl.linear", "payloadctl.control.mpc"),
                                   ("payloadctl.sim.plant", "payloadctl.store.flight"),
                                   ("payloadctl.store.flight", "payloadctl.sim.plant")}
    assert import_cycles(g) == [["payloadctl.control.mpc", "payloadctl.linear"],
                                ["payloadctl.sim.plant", "payloadctl.store.flight"]]
