"""The package's import rule (docs/architecture.md): envs -> wrappers -> data -> agents -> bench -> cli, each
importing only from its left; locomotion training imports envs, never the reverse; no torch under envs or
wrappers; and no import inside a function to dodge a cycle where one was dodged before (the Spot robot layer and
locomotion training)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import sg_bench

ROOT = Path(sg_bench.__file__).parent
ORDER = ("envs", "wrappers", "data", "agents", "bench", "cli")
# Imported by every layer; they import nothing of the package.
FOUNDATION = ("errors", "argtypes", "provenance", "processes", "tiers", "_version")


def layer(module: str) -> str:
    """``sg_bench.envs.robots.spot`` -> ``envs``; ``sg_bench.cli`` -> ``cli``; ``sg_bench`` -> ``""``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def imports(path: Path) -> list[tuple[int, str, bool]]:
    """(line, imported module, inside a function) for every absolute import in `path`."""
    out = []

    def visit(node, in_function):
        for child in ast.iter_child_nodes(node):
            inner = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef))
            if isinstance(child, ast.Import):
                out.extend((child.lineno, a.name, in_function) for a in child.names)
            elif isinstance(child, ast.ImportFrom) and child.module and child.level == 0:
                out.append((child.lineno, child.module, in_function))
            visit(child, inner)

    visit(ast.parse(path.read_text()), False)
    return out


MODULES = sorted(p for p in ROOT.rglob("*.py"))


def module_name(path: Path) -> str:
    return ".".join(("sg_bench", *path.relative_to(ROOT).with_suffix("").parts)).removesuffix(".__init__")


def test_each_layer_imports_only_from_its_left():
    bad = []
    for path in MODULES:
        me = layer(module_name(path))
        for line, name, _ in imports(path):
            if not name.startswith("sg_bench.") or layer(name) in (me, *FOUNDATION):
                continue
            other = layer(name)
            if me == "":  # the package's __init__ registers the envs
                ok = other == "envs"
            elif me == "locomotion":
                ok = other == "envs"
            elif me in FOUNDATION:
                ok = False
            else:
                ok = me in ORDER and other in ORDER and ORDER.index(other) < ORDER.index(me)
            if not ok:
                bad.append(f"{path.relative_to(ROOT.parent)}:{line} ({me or 'sg_bench'}) imports {name}")
    assert not bad, "imports against the layer order:\n" + "\n".join(bad)


def test_no_torch_under_envs_or_wrappers():
    """None at all in envs; in wrappers only inside the optional learned encoders' and detectors' functions."""
    bad = [f"{p.relative_to(ROOT.parent)}:{line} imports {name}" for p in MODULES
           if layer(module_name(p)) in ("envs", "wrappers")
           for line, name, inside in imports(p) if name.split(".")[0] in ("torch", "stable_baselines3")
           and (layer(module_name(p)) == "envs" or not inside)]
    assert not bad, bad


@pytest.mark.parametrize("folder", ["envs/robots", "envs/spot", "locomotion"])
def test_no_package_import_inside_a_function(folder):
    bad = [f"{p.relative_to(ROOT.parent)}:{line} imports {name} inside a function"
           for p in sorted((ROOT / folder).rglob("*.py")) for line, name, inside in imports(p)
           if inside and name.startswith("sg_bench")]
    assert not bad, bad
