"""Shared fixtures. Models are built once per session (building is cheap, but the
posture env's jitted functions are not)."""
import os

# Deterministic GPU reductions: "same key, same trajectory" holds bitwise on CPU by default; on
# GPUs XLA's scatter/segment sums (MJX contacts) use atomics unless this flag is set.
os.environ.setdefault("XLA_FLAGS", "--xla_gpu_deterministic_ops=true")
os.environ.setdefault("JAX_PLATFORMS", "cpu")
# Subprocess runs of train.py / evaluate.py (the CLI tests) compile the PPO loops afresh in every
# process, and on 2-core CI machines XLA:CPU's compile dominates them: they get LLVM at -O0,
# which compiles those loops about 2x faster (test_train.py's two runs: 94 s -> 51 s). The tests'
# own process keeps the default level: at -O0 MJX physics runs many times slower (test_physics_c
# took > 7 min). XLA reads XLA_FLAGS once per process, at its first compile, so that compile
# happens here, before the flag is added for the children.
import jax  # noqa: E402

jax.jit(lambda x: x + 1)(1.0).block_until_ready()
O0 = "--xla_backend_optimization_level=0"
if "xla_backend_optimization_level" not in os.environ["XLA_FLAGS"]:
    os.environ["XLA_FLAGS"] += " " + O0

import pathlib

import pytest

REFERENCE = pathlib.Path(__file__).resolve().parents[2] / "shared" / "reference" / "menagerie_unitree_go2"


@pytest.fixture(scope="session")
def model():
    from jaxemg.robot import builder
    return builder.build_model()


@pytest.fixture(scope="session")
def reference_dir():
    if not (REFERENCE / "go2_mjx.xml").exists():
        pytest.skip(f"Menagerie reference not found at {REFERENCE}")
    return REFERENCE


@pytest.fixture(scope="session")
def gl():
    """Skips (naming the reason) where MuJoCo's offscreen renderer has no OpenGL backend."""
    from jaxemg.sim import render as R
    try:
        R.ensure_gl(probe=True)
    except R.RenderError as e:
        pytest.skip(f"no OpenGL backend for MuJoCo's offscreen renderer here: {e}")
