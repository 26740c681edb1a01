"""Data-parallel PPO (jaxemg.rl.sharding) on CPU.

JAX fixes the device count at import and the rest of the suite runs with one CPU device, so
every check runs in a subprocess: with ``XLA_FLAGS=--xla_force_host_platform_device_count=2``
(two CPU devices in one process), or as two ``jax.distributed`` processes with one CPU device
each (gloo collectives). The tiny env is tests/test_ppo.py's PointGoalEnv.

"Equal" means: the sharded update on 2 devices vs the same 2-shard program on one device
(``reference_update``, the per-shard shuffling layout) within rtol = atol = 1e-5 after two
iterations; one sharded minibatch step vs the plain step on the global minibatch, and the
sharded normalizer merge vs the global batch, within rtol = 1e-5, atol = 1e-6.
"""
import json
import os
import socket
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from jaxemg.rl import checkpoint as ckpt

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TESTS = os.path.join(ROOT, "tests")
TINY_PPO = ["ppo.num_envs=8", "ppo.unroll_length=5", "ppo.num_minibatches=2", "ppo.update_epochs=2",
            "ppo.actor_hidden=[16]", "ppo.critic_hidden=[16]", "ppo.learning_rate=0.003", "ppo.num_iterations=2",
            "run.checkpoint_every=2", "run.tensorboard=false"]
# test_train.py's tiny posture-env run (C MuJoCo backend), without domain randomization and the
# scripted arm: this test checks devices, checkpoints and resume, not the env, and the two off
# roughly halve the compile time of the env's reset and step (twice: the run and the resume).
TINY_POSTURE = ["env.physics.backend=mujoco", "env.episode_length=20", "env.randomization.enabled=false",
                "env.arm_motion.enabled=false", "ppo.num_envs=4", "ppo.unroll_length=8",
                "ppo.num_minibatches=2", "ppo.update_epochs=1", "ppo.actor_hidden=[16]", "ppo.critic_hidden=[16]",
                "ppo.num_iterations=2", "run.checkpoint_every=2", "run.tensorboard=false"]


# The subprocesses' time is almost all XLA compilation (tiny runs, a few iterations); CPU codegen
# at -O0 roughly halves it. Every comparison here is between programs compiled with the same flags
# (in one process, or the two distributed processes); -O0 is not for the rest of the suite: it
# slows long rollouts (MJX) many times over.
FAST_COMPILE = "--xla_backend_optimization_level=0"


def _env(devices: int | None) -> dict:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([ROOT, TESTS]), JAX_PLATFORMS="cpu")
    env["XLA_FLAGS"] = FAST_COMPILE + ("" if devices is None else f" --xla_force_host_platform_device_count={devices}")
    return env


def _python(code: str, devices: int | None = 2, args=(), timeout=600):
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code), *map(str, args)], cwd=ROOT,
                          env=_env(devices), capture_output=True, text=True, timeout=timeout)


def _ok(r):
    assert r.returncode == 0, f"stdout:\n{r.stdout[-3000:]}\nstderr:\n{r.stderr[-5000:]}"
    return r


EQUAL = """
import dataclasses, functools
import jax, jax.numpy as jnp, numpy as np
from jax.sharding import PartitionSpec as P
from jaxemg import config as C
from jaxemg.posture.train_config import TrainConfig
from jaxemg.rl import distributions as D, normalizer as N, ppo, sharding as S
from test_ppo import PointGoalEnv
import test_sharding as T

assert jax.device_count() == 2, jax.devices()
cfg = C.apply_overrides(TrainConfig(), T.TINY_PPO).ppo
tr = ppo.make_train(PointGoalEnv(), cfg)
mesh = S.make_mesh("all")
s0 = jax.jit(tr.init)(jax.random.PRNGKey(3))

# (1) two sharded iterations == the 2-shard layout computed on one device
upd, ref = S.make_update(tr, mesh), S.reference_update(tr, 2)
a, ma = upd(S.put_state(s0, mesh))
a, ma = upd(a)
b, mb = ref(s0)
b, mb = ref(b)
assert int(a.iteration) == 2 and int(a.env_steps) == 2 * cfg.batch_size
assert a.env_state.obs.sharding.spec == P("data")
assert a.actor_params["params"]["loc"]["kernel"].sharding.is_fully_replicated
for (path, x), y in zip(jax.tree_util.tree_flatten_with_path(a)[0], jax.tree.leaves(b)):
    np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-5, err_msg=jax.tree_util.keystr(path))
    if x.sharding.is_fully_replicated:  # replicas stay bitwise identical
        shards = [np.asarray(s.data) for s in x.addressable_shards]
        assert all(np.array_equal(shards[0], s) for s in shards[1:]), jax.tree_util.keystr(path)
for k in ma:
    np.testing.assert_allclose(np.asarray(ma[k]), np.asarray(mb[k]), rtol=1e-5, atol=1e-5, err_msg=k)
assert not bool(ma["nonfinite"])
k = lambda s: np.asarray(s.actor_params["params"]["loc"]["kernel"])
assert np.max(np.abs(k(b) - k(s0))) > 1e-3

# (2) one minibatch step: shard halves + pmean == the plain step on the global minibatch
M = 16
ks = jax.random.split(jax.random.PRNGKey(7), 5)
mbatch = {"obs": jax.random.normal(ks[0], (M, tr.obs_size)),
          "priv": jax.random.normal(ks[1], (M, tr.privileged_obs_size)),
          "raw": jax.random.normal(ks[2], (M, 13)),
          # shard halves with different means: local advantage normalization would differ
          "adv": jnp.concatenate([3.0 + jnp.arange(8.0), -1.0 - 0.5 * jnp.arange(8.0)]),
          "ret": jax.random.normal(ks[3], (M,)), "value": jax.random.normal(ks[4], (M,))}
params = {"actor": s0.actor_params, "critic": s0.critic_params}
dist = tr.actor.apply(params["actor"], mbatch["obs"])  # a behaviour log-prob near the current one
mbatch["logp"] = D.log_prob(dist, mbatch["raw"]) + 0.2 * jax.random.normal(ks[0], (M,))
plain = jax.jit(tr.sgd_step)((params, s0.opt_state), mbatch)
sharded = jax.jit(jax.shard_map(functools.partial(tr.sgd_step, axis_name="data"), mesh=mesh,
                                in_specs=((P(), P()), P("data")), out_specs=P(), check_vma=False))(
    (params, s0.opt_state), mbatch)
for x, y in zip(jax.tree.leaves(sharded), jax.tree.leaves(plain)):
    np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-6)

# (3) normalizer statistics of the global batch (T, B, size), B split over the devices
stats = N.update(N.init(5), 2.0 + jax.random.normal(ks[0], (4, 6, 5)))
x = jnp.concatenate([jax.random.normal(ks[1], (3, 4, 5)) - 4.0, 3.0 * jax.random.normal(ks[2], (3, 4, 5)) + 1.0],
                    axis=1)  # the two halves differ: per-shard statistics would not match
glob = N.update(stats, x)
shard = jax.jit(jax.shard_map(functools.partial(N.update, axis_name="data"), mesh=mesh,
                              in_specs=(P(), P(None, "data")), out_specs=P(), check_vma=False))(stats, x)
for u, v in zip(jax.tree.leaves(shard), jax.tree.leaves(glob)):
    np.testing.assert_allclose(np.asarray(u), np.asarray(v), rtol=1e-5, atol=1e-6)

# (4) device counts: errors name the numbers
for bad in ("0", "5", "two"):
    try:
        S.select_devices(bad)
    except C.ConfigError as e:
        print(e)
    else:
        raise AssertionError(bad)
try:
    S.reference_update(tr, 3)
except C.ConfigError as e:
    print(e)
print("OK")
"""


@pytest.mark.slow
def test_sharded_update_equals_single_device_layout():
    out = _ok(_python(EQUAL)).stdout
    assert "between 1 and the 2 available local cpu device(s)" in out and "'two'" in out
    assert "ppo.num_envs=8 is not divisible by the 3 devices" in out


@pytest.mark.slow
def test_train_cli_two_devices_checkpoint_once_resume_and_evaluate(tmp_path):
    """train.py --devices 2 writes one run directory and one checkpoint per save (the global
    state); a one-device resume and evaluate's policy loader read it."""
    sets = [a for kv in TINY_POSTURE + [f"run.runs_dir={tmp_path}", "run.name=cli"] for a in ("--set", kv)]
    r = _ok(subprocess.run([sys.executable, "train.py", "--devices", "2", *sets], cwd=ROOT, env=_env(2),
                           capture_output=True, text=True, timeout=600))
    run_dir = os.path.join(tmp_path, "cli")
    assert f"run directory: {run_dir}" in r.stdout and "devices=2" in r.stdout
    assert "it 2/2" in r.stderr  # progress bar
    assert os.listdir(tmp_path) == ["cli"]
    blob = json.load(open(os.path.join(run_dir, "config.json")))
    assert blob["config"]["ppo"]["num_envs"] == 4 and blob["launch"] == {"devices": 2, "processes": 1}
    assert ckpt.steps(run_dir) == [2]
    meta = ckpt.restore_meta(run_dir)
    assert meta["devices"] == 2 and meta["iteration"] == 2 and meta["env_steps"] == 2 * 4 * 8
    with open(os.path.join(run_dir, "metrics.csv")) as f:
        assert len(f.read().strip().splitlines()) == 1 + 2
    # errors name the numbers
    bad = subprocess.run([sys.executable, "train.py", "--devices", "3", *sets], cwd=ROOT, env=_env(2),
                         capture_output=True, text=True, timeout=600)
    assert bad.returncode == 2 and "2 available" in bad.stderr, bad.stderr[-2000:]
    # resume on one device (the checkpoint holds the global state), then evaluate's loader
    r = _ok(subprocess.run([sys.executable, "train.py", "--resume", run_dir, "--devices", "1",
                            "--set", "ppo.num_iterations=3"], cwd=ROOT, env=dict(_env(None), JAX_LOG_COMPILES="1"),
                           capture_output=True, text=True, timeout=600))
    assert "resumed" in r.stdout and ckpt.steps(run_dir) == [2, 3]
    # the restore needs only the state's structure: the update is compiled, init is not
    assert "compilation of jit(update)" in r.stderr and "compilation of jit(init)" not in r.stderr
    assert ckpt.restore_meta(run_dir)["devices"] == 1
    from jaxemg.posture.policy_loading import load_run
    _, _, env, policy, step, _ = load_run(run_dir)
    assert step == 3
    act = np.asarray(policy(np.zeros(env.observation_size, np.float32)))
    assert act.shape == (13,) and np.all(np.isfinite(act))


PROCESS = """
import sys
import numpy as np
pid, port, out = int(sys.argv[1]), sys.argv[2], sys.argv[3]
from jaxemg.rl import sharding as S
S.initialize_distributed(f"localhost:{port}", 2, pid)
import jax
assert (jax.process_count(), jax.device_count(), jax.local_device_count()) == (2, 2, 1)
from jaxemg import config as C
from jaxemg.posture.train_config import TrainConfig
from jaxemg.rl import runner
from test_ppo import PointGoalEnv
import test_sharding as T

cfg = C.apply_overrides(TrainConfig(), T.TINY_PPO)
state, _ = runner.train(cfg, PointGoalEnv(), run_dir=f"{out}/run", log=print)
g = S.gather_state(state)  # collective
leaves = jax.tree.leaves((g.actor_params, g.critic_params, g.obs_stats, g.env_state.obs))
np.savez(f"{out}/state_{pid}.npz", *leaves)
print("done", pid, int(state.iteration))
"""


@pytest.mark.slow
def test_two_process_distributed_cpu(tmp_path):
    with socket.socket() as s:
        s.bind(("localhost", 0))
        port = s.getsockname()[1]
    procs = [subprocess.Popen([sys.executable, "-c", textwrap.dedent(PROCESS), str(i), str(port), str(tmp_path)],
                              cwd=ROOT, env=_env(None), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i in range(2)]
    outs = []
    try:
        for p in procs:
            outs.append(p.communicate(timeout=600))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    for p, (o, e) in zip(procs, outs):
        assert p.returncode == 0, f"stdout:\n{o[-3000:]}\nstderr:\n{e[-5000:]}"
    a, b = (np.load(tmp_path / f"state_{i}.npz") for i in range(2))
    assert len(a.files) == len(b.files) > 3
    for k in a.files:
        np.testing.assert_array_equal(a[k], b[k])
    # written once, by process 0: one run directory, one checkpoint, one metrics row per iteration
    run_dir = str(tmp_path / "run")
    assert ckpt.steps(run_dir) == [2]
    meta = ckpt.restore_meta(run_dir)
    assert meta["devices"] == 2 and meta["processes"] == 2
    with open(os.path.join(run_dir, "metrics.csv")) as f:
        assert len(f.read().strip().splitlines()) == 1 + 2
    assert "data-parallel over 2 devices (2 process(es))" in outs[0][0] and "data-parallel" not in outs[1][0]
