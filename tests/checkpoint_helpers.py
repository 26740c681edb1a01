"""Helpers of the damaged-checkpoint tests (tests/test_checkpoint.py, tests/test_damaged_runs.py)."""
import os


def truncate_array_files(step_dir: str) -> list[str]:
    """Cuts every array data file of a checkpoint step to half its size; returns their paths.
    (Cutting only the largest file was not always enough: OCDBT spreads a step's arrays over
    several files, and a restore of the step once read nothing from that file's second half.)"""
    data = os.path.join(step_dir, "state", "ocdbt.process_0", "d")
    paths = sorted(os.path.join(data, f) for f in os.listdir(data))
    for path in paths:
        with open(path, "r+b") as f:
            f.truncate(os.path.getsize(path) // 2)
    return paths


def files_of(d: str) -> dict[str, bytes]:
    """{relative path: bytes} of every file under a directory."""
    out = {}
    for root, _, names in os.walk(d):
        for n in names:
            with open(os.path.join(root, n), "rb") as f:
                out[os.path.relpath(os.path.join(root, n), d)] = f.read()
    return out
