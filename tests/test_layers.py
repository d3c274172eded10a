"""advjax's folders are its layers: no module imports from a layer above its own (at any depth of the function)."""

import ast
import glob
import os

from tests.helpers import ROOT

# lowest first; a module may import its own layer and those below it
LAYERS = [
    ("base", {"advjax.types", "advjax.errors", "advjax.config", "advjax.files"}),
    ("agents", {"advjax.agents"}),
    ("training", {"advjax.training"}),
    ("io", {"advjax.io"}),
    ("evaluation", {"advjax.evaluation"}),
    ("run", {"advjax.run"}),
    ("deploy", {"advjax.deploy"}),
]


def layer_of(module: str) -> int:
    for i, (_, prefixes) in enumerate(LAYERS):
        if any(module == p or module.startswith(p + ".") for p in prefixes):
            return i
    raise AssertionError(f"{module} is in no layer")


def imported(tree: ast.AST):
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("advjax"):
            if node.module == "advjax":
                yield from (f"advjax.{a.name}" for a in node.names)
            else:
                yield node.module
        elif isinstance(node, ast.Import):
            yield from (a.name for a in node.names if a.name.startswith("advjax."))


def test_every_module_sits_in_a_folder_of_its_layer_and_imports_only_downwards():
    modules = sorted(glob.glob(os.path.join(ROOT, "advjax", "**", "*.py"), recursive=True))
    flat = [m for m in modules if os.path.dirname(m) == os.path.join(ROOT, "advjax") and not m.endswith("__init__.py")]
    assert {os.path.basename(m) for m in flat} == {"types.py", "errors.py", "config.py", "files.py"}
    upward = []
    for path in modules:
        rel = os.path.relpath(path, ROOT)[:-3].replace(os.sep, ".").removesuffix(".__init__")
        mine = layer_of(rel) if rel != "advjax" else 0
        for target in imported(ast.parse(open(path).read())):
            if layer_of(target) > mine:
                upward.append(f"{rel} -> {target}")
    assert not upward, upward


def test_the_layer_check_sees_an_upward_import():
    tree = ast.parse("def f():\n    from advjax.run import cli\n")
    assert layer_of(next(imported(tree))) > layer_of("advjax.training.acting")
