"""Shared fixtures. Models are built once per session (building is cheap, but the
posture env's jitted functions are not)."""
import os

# Deterministic GPU reductions: "same key, same trajectory" holds bitwise on CPU by default; on
# GPUs XLA's scatter/segment sums (MJX contacts) use atomics unless this flag is set.
os.environ.setdefault("XLA_FLAGS", "--xla_gpu_deterministic_ops=true")
os.environ.setdefault("JAX_PLATFORMS", "cpu")
# JAX's persistent compilation cache: many test files (each in its own xdist worker) compile the
# same programs (the posture env's step, the fit, the VLA's sampler) at the same shapes; a
# compile the first file paid is read back by the next (CPU: e.g. the posture env's step 190 s
# -> 30 s on a loaded 2-core machine). Outside the repository (tempdir, per user); it only ever
# skips XLA's compile of an identical program. JAXEMG_TEST_JAX_CACHE=0 turns it off.
if os.environ.get("JAXEMG_TEST_JAX_CACHE", "1") != "0":
    import tempfile

    os.environ.setdefault("JAX_COMPILATION_CACHE_DIR",
                          os.path.join(tempfile.gettempdir(), f"jaxemg-test-jax-cache-{os.getuid()}"))
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
    os.environ.setdefault("JAX_COMPILATION_CACHE_MAX_SIZE", str(4 << 30))   # bytes; oldest entries go first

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
    from jaxemg import gl as G
    try:
        G.ensure_gl(probe=True)
    except G.RenderError as e:
        pytest.skip(f"no OpenGL backend for MuJoCo's offscreen renderer here: {e}")


@pytest.fixture(scope="session", autouse=True)
def precision_audit():
    """JAXEMG_PRECISION_AUDIT=FILE: records every float32 matmul the tests trace and writes
    those at JAX's default precision (TF32 on Hopper GPUs), one call site a line, to FILE."""
    path = os.environ.get("JAXEMG_PRECISION_AUDIT")
    if not path:
        yield
        return
    from jaxemg.precision import record_matmuls
    with record_matmuls() as found:
        yield
    sites = {}
    for site, full in found:
        if not full:
            sites[site.where] = sites.get(site.where, 0) + 1
    with open(f"{path}.{os.getpid()}", "w") as f:
        for where, n in sorted(sites.items()):
            f.write(f"{where}\t{n}\n")


@pytest.fixture(scope="session")
def export_dir(tmp_path_factory):
    """A posture export of the tiny test run (tests/export_helpers.py): its manifest serves the
    rule switch; its policy is untrained."""
    from export_helpers import make_tiny_run
    from jaxemg.export import exporter

    base = tmp_path_factory.mktemp("posture_export")
    run = make_tiny_run(str(base / "run"))
    _, out = exporter.export_run(run.run_dir, str(base / "export"), log=lambda *_: None)
    return out


# The tiny posture run shared by tests/test_evaluate.py and tests/test_damaged_runs.py (trained
# once per test process): tests/test_train.py's tiny config (C MuJoCo backend), three iterations
# with a checkpoint after each, trained without domain randomization and the scripted arm (about
# half the compile time of the env's reset and step). Tests that damage or edit it copy it first.
TINY_POSTURE_RUN = ["env.physics.backend=mujoco", "env.episode_length=20", "env.randomization.enabled=false",
                    "env.arm_motion.enabled=false", "ppo.num_envs=4", "ppo.unroll_length=8",
                    "ppo.num_minibatches=2", "ppo.update_epochs=1", "ppo.actor_hidden=[16]",
                    "ppo.critic_hidden=[16]", "ppo.num_iterations=3", "run.checkpoint_every=1",
                    "run.tensorboard=false"]


@pytest.fixture(scope="session")
def tiny_posture_run(tmp_path_factory):
    """(TrainConfig, env, run directory, final TrainState) of the trained TINY_POSTURE_RUN; the
    env is policy_loading.env_for's (the one evaluate.py's loader builds for the run's env config,
    so evaluations without env overrides reuse its compiled functions). Treat it as read-only."""
    from jaxemg import config as C
    from jaxemg.posture import policy_loading as PL
    from jaxemg.posture.train_config import TrainConfig
    from jaxemg.rl import runner

    cfg = C.apply_overrides(TrainConfig(), TINY_POSTURE_RUN)
    env = PL.env_for(cfg.env)
    run_dir = str(tmp_path_factory.mktemp("tiny_posture_run") / "tiny")
    final, _ = runner.train(cfg, env, run_dir=run_dir, log=lambda *_: None)
    return cfg, env, run_dir, final
