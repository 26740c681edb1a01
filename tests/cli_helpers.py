"""evaluate.py's main() imported from the repository root (it is a script, not a module)."""
import importlib.util
import os

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def evaluate_main():
    """The ``main(argv) -> exit code`` of the repository's evaluate.py (a fresh module each call)."""
    spec = importlib.util.spec_from_file_location("evaluate_cli", os.path.join(ROOT, "evaluate.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.main
