"""Fail when a module uses another module's private names (``_name``), tests and bench included.

Checked: ``from jaxemg.x import _name`` and ``alias._name`` where ``alias`` is a jaxemg module
imported in the file (``from jaxemg.x import y as alias`` / ``import jaxemg.x as alias``).
Inside one package's own ``__init__``-less siblings nothing is exempt: a helper used by two
modules is public. Usage: python .ci/private_names.py [DIR ...] (default: jaxemg tests bench).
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


def violations(path: pathlib.Path) -> list[str]:
    tree = ast.parse(path.read_text(), str(path))
    aliases: dict[str, str] = {}
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("jaxemg") and a.asname:
                    aliases[a.asname] = a.name
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("jaxemg"):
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


def main(argv: list[str]) -> int:
    dirs = argv or ["jaxemg", "tests", "bench"]
    found = [v for d in dirs for f in sorted(pathlib.Path(d).rglob("*.py")) for v in violations(f)]
    for v in found:
        print(v)
    print(f"private names used across modules: {len(found)}")
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
