"""Policy-only copies of runs (jaxemg.rl.slim): the GPU config's checkpoints are ~98 MiB, almost
all of it the 8,192 environments' state, too big to bring back from a device. The slim copy
loads as the same policy, keeps the rest of the state, refuses to resume in one line and leaves
nothing half-written on bad input."""
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from jaxemg.posture import policy_loading as PL
from jaxemg.rl import checkpoint as ckpt
from jaxemg.rl import runner
from jaxemg.rl import slim as S

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _tree_bytes(path):
    return sum(os.path.getsize(os.path.join(d, f)) for d, _, fs in os.walk(path) for f in fs)


@pytest.mark.slow
def test_slim_copy_is_the_same_policy_without_the_env_state(tiny_posture_run, tmp_path):
    cfg, env, run_dir, final = tiny_posture_run
    out = tmp_path / "slim"
    assert S.slim_run(run_dir, out, [2, 3]) == [2, 3]
    assert ckpt.steps(out) == [2, 3] and os.path.isfile(out / "config.json") and os.path.isfile(out / "metrics.csv")
    values, meta = ckpt.read_all(out, 3)
    full, full_meta = ckpt.read_all(run_dir, 3)
    dropped = {k for k in full if k.startswith("env_state")}
    assert dropped and set(values) == set(full) - dropped and meta["slim"]["dropped"] == sorted(dropped)
    for k, v in values.items():                        # every kept leaf byte for byte
        np.testing.assert_array_equal(v, full[k])
    assert {k: v for k, v in meta.items() if k != "slim"} == full_meta
    assert _tree_bytes(ckpt.step_dir(out, 3)) < _tree_bytes(ckpt.step_dir(run_dir, 3))
    a, b = PL.load_policy(run_dir), PL.load_policy(out)
    assert b.step == 3 and b.config == a.config
    obs = np.random.default_rng(0).normal(size=(32, env.observation_size)).astype(np.float32)
    np.testing.assert_array_equal(np.asarray(jax.jit(b.policy)(obs)), np.asarray(jax.jit(a.policy)(obs)))
    with pytest.raises(ckpt.CheckpointError, match="is a policy-only copy .* does not resume"):
        runner.train(cfg, env, run_dir=str(out), resume=True, log=lambda *_: None)
    assert ckpt.steps(out) == [2, 3]                   # the refused resume wrote nothing


@pytest.mark.slow
def test_slim_cli_bad_input_is_one_line_and_writes_nothing(tiny_posture_run, tmp_path):
    run_dir = tiny_posture_run[2]

    def cli(*args):
        r = subprocess.run([sys.executable, "-m", "jaxemg.rl.slim", *args], cwd=ROOT, capture_output=True,
                           text=True, timeout=300, env={**os.environ, "JAX_PLATFORMS": "cpu"})
        return r.returncode, [ln for ln in r.stderr.splitlines() if ln.strip()]

    rc, err = cli(run_dir, "--out", str(tmp_path / "a"), "--steps", "7")
    assert rc == 2 and len(err) == 1 and "has no checkpoint 7; available: [1, 2, 3]" in err[0]
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "keep.txt").write_text("mine")
    rc, err = cli(run_dir, "--out", str(tmp_path / "b"))
    assert rc == 2 and len(err) == 1 and "is not empty" in err[0]
    assert os.listdir(tmp_path / "b") == ["keep.txt"]
    rc, err = cli(str(tmp_path / "nothing"), "--out", str(tmp_path / "c"))
    assert rc == 2 and len(err) == 1 and "has no finished checkpoint" in err[0] and not (tmp_path / "c").exists()
