"""Shared fixtures. Models are built once per session (building is cheap, but the
posture env's jitted functions are not)."""
import os

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=true")
os.environ.setdefault("JAX_PLATFORMS", "cpu")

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
