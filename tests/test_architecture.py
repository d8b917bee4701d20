"""The package's map holds: each subpackage imports only itself and the floors below it, no
module imports one of the package's inside a function (the way an import circle hides), and
modules and functions stay small."""
import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "mi_nerf"
# The floors, bottom first: a module may import its own floor and those below it.
FLOORS = [("errors", "progress"), ("data",), ("fields",), ("render",), ("train",), ("plugins",), ("apps",)]
FLOOR = {name: k for k, names in enumerate(FLOORS) for name in names}
# The one import of the package's own inside a function, for a reason other than a circle: the
# plugins are (re)imported after a Mitsuba variant is set (their classes derive from its base
# classes). (Other libraries may load where they are needed: matplotlib, scikit-image.)
DEFERRED = {("plugins/variant.py", "mi_nerf.plugins")}
MODULES = sorted(p for p in PACKAGE.rglob("*.py"))


def _unit(path: Path) -> str:
    """The floor name of a module: its subpackage, or its own name at the top."""
    rel = path.relative_to(PACKAGE)
    return rel.parts[0] if len(rel.parts) > 1 else rel.stem


def _imported(path: Path, node) -> list:
    """The mi_nerf units (subpackage or top-level module names) an import node names, or the
    module it names outside the package."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    if not node.level:
        return [node.module]
    base = path.relative_to(PACKAGE).parent.parts
    base = base[:len(base) - (node.level - 1)] if node.level > 1 else base
    target = list(base) + (node.module.split(".") if node.module else [])
    if target:
        return ["mi_nerf." + ".".join(target)]
    return ["mi_nerf." + a.name for a in node.names]


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_imports_go_down_the_floors(path):
    if path.relative_to(PACKAGE).parts in (("__init__.py",), ("__main__.py",)):
        return  # the package's entry points sit above every floor
    own = FLOOR[_unit(path)]
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if not isinstance(node, (ast.Import, ast.ImportFrom)):
            continue
        for name in _imported(path, node):
            if name.startswith("mi_nerf."):
                unit = name.split(".")[1]
                assert FLOOR[unit] <= own, f"{path.name} (floor {_unit(path)}) imports {name} from above it"


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_no_import_inside_a_function_but_the_named_ones(path):
    rel = str(path.relative_to(PACKAGE))
    for fn in ast.walk(ast.parse(path.read_text())):
        if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for node in ast.walk(fn):
                if isinstance(node, (ast.Import, ast.ImportFrom)):
                    for name in filter(lambda n: n.startswith("mi_nerf."), _imported(path, node)):
                        assert any(rel == r and name.startswith(m) for r, m in DEFERRED), \
                            f"{rel}: {fn.name} imports {name} inside the function"


def test_modules_and_functions_stay_small():
    for path in MODULES:
        text = path.read_text()
        assert len(text.splitlines()) <= 400, f"{path} has {len(text.splitlines())} lines"
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                assert length <= 60, f"{path.relative_to(PACKAGE)}: {node.name} has {length} lines"
