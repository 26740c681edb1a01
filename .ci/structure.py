"""Structure checks of .ci/run (the import layers are import-linter's: pyproject.toml).

1. No private names across modules, tests, bench and studies included: ``from jaxemg.x import _name``
   (or from a sibling test module / bench or studies script)
   and ``alias._name`` where ``alias`` is a jaxemg module imported in the file (``from jaxemg.x
   import y as alias`` / ``import jaxemg.x as alias``). A helper used by two modules is public.
2. Sizes in jaxemg/: no module over MAX_MODULE lines, no function over MAX_FUNCTION lines.

Usage: python .ci/structure.py   (exit 1 listing every violation).
"""
from __future__ import annotations

import ast
import importlib.util
import pathlib
import sys


def _is_module(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):
        return False


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


LOCAL_MODULES = {p.stem for d in ("tests", "bench", "studies") for p in pathlib.Path(d).glob("*.py")}
"""Test helpers and scripts imported by their siblings (``from test_ppo import PointGoalEnv``)."""


def _first_party(module: str) -> bool:
    return module.split(".")[0] in ("jaxemg", "bench", "studies") or module in LOCAL_MODULES


def violations(path: pathlib.Path) -> list[str]:
    tree = ast.parse(path.read_text(), str(path))
    aliases: dict[str, str] = {}
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("jaxemg") and a.asname:
                    aliases[a.asname] = a.name
        elif isinstance(node, ast.ImportFrom) and node.module and _first_party(node.module):
            for a in node.names:
                full = f"{node.module}.{a.name}"
                if _private(a.name):
                    out.append(f"{path}:{node.lineno}: imports {full}")
                elif _is_module(full):
                    aliases[a.asname or a.name] = full
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                and node.value.id in aliases and _private(node.attr)):
            out.append(f"{path}:{node.lineno}: uses {aliases[node.value.id]}.{node.attr}")
    return out


MAX_MODULE, MAX_FUNCTION = 500, 100


def size_violations(path: pathlib.Path) -> list[str]:
    src = path.read_text()
    out = []
    lines = src.count("\n")
    if lines > MAX_MODULE:
        out.append(f"{path}: {lines} lines (> {MAX_MODULE})")
    for node in ast.walk(ast.parse(src, str(path))):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            n = node.end_lineno - node.lineno + 1
            if n > MAX_FUNCTION:
                out.append(f"{path}:{node.lineno}: function {node.name} has {n} lines (> {MAX_FUNCTION})")
    return out


def main(argv: list[str]) -> int:
    private = [v for d in ("jaxemg", "tests", "bench", "studies") for f in sorted(pathlib.Path(d).rglob("*.py"))
               for v in violations(f)]
    sizes = [v for f in sorted(pathlib.Path("jaxemg").rglob("*.py")) for v in size_violations(f)]
    for v in private + sizes:
        print(v)
    print(f"structure: {len(private)} private names used across modules, {len(sizes)} oversized modules / functions")
    return 1 if private or sizes else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
