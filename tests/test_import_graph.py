"""The import graph of the models wing (issue 23): the file layer never imports control design or the
search, the computing core never imports the file layer's controller or search modules, and no
import cycle runs through them (imports inside functions count: they are edges all the same)."""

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


#: the modules that design or run a controller (control.limits and control.shaper's kinds are constants the file layer checks against)
DESIGN = ("payloadctl.control.condensed", "payloadctl.control.mpc", "payloadctl.control.export",
          "payloadctl.control.structured", "payloadctl.control.solver", "payloadctl.control.closed_loop",
          "payloadctl.control.offboard", "payloadctl.cli", "payloadctl.runner")


def test_store_never_imports_control_and_models_never_import_the_controller_file():
    """The file layer reads and writes the core's types but runs none of its design (the direction
    check is linear.wrong_way_inputs, the controller's matrices linear.expand_model); the models
    never import the file layer."""
    for module, targets in graph().items():
        if module.startswith("payloadctl.store"):
            bad = {t for t in targets if t.startswith(DESIGN)}
            assert not bad, (module, bad)
        if module.startswith("payloadctl.models"):  # the core reads and writes no file (Search's file: store.search)
            assert not {t for t in targets if t.startswith("payloadctl.store")}, module


def test_no_import_cycle_through_the_models_wing():
    g = graph()
    wing = [m for m in g if m.startswith(("payloadctl.models", "payloadctl.store.model", "payloadctl.linear",
                                          "payloadctl.control.export", "payloadctl.control.condensed"))]

    def reaches(start, goal, seen):
        for nxt in g[start]:
            if nxt == goal:
                return True
            if nxt not in seen and nxt.startswith("payloadctl.models"):
                seen.add(nxt)
                if reaches(nxt, goal, seen):
                    return True
        return False

    cycles = [m for m in wing if m.startswith("payloadctl.models") and reaches(m, m, set())]
    assert not cycles, cycles
