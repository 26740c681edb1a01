"""Helpers of the damaged-checkpoint tests (tests/test_checkpoint.py, tests/test_damaged_runs.py)."""
import os


def truncate_largest_array_file(step_dir: str) -> str:
    """Cuts the largest array data file of a checkpoint step to half its size; returns its path."""
    data = os.path.join(step_dir, "state", "ocdbt.process_0", "d")
    path = max((os.path.join(data, f) for f in os.listdir(data)), key=os.path.getsize)
    with open(path, "r+b") as f:
        f.truncate(os.path.getsize(path) // 2)
    return path


def files_of(d: str) -> dict[str, bytes]:
    """{relative path: bytes} of every file under a directory."""
    out = {}
    for root, _, names in os.walk(d):
        for n in names:
            with open(os.path.join(root, n), "rb") as f:
                out[os.path.relpath(os.path.join(root, n), d)] = f.read()
    return out
