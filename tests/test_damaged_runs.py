"""Damaged checkpoints of whole runs, as users meet them: the newest checkpoint of a tiny
posture run has truncated array files. ``evaluate.py`` and a resume name it in one line and
fall back to the newest checkpoint that reads (the resume moves the damaged one aside, kept,
and saves its step afresh); with none readable both stop with a one-line error. Also the
trainer-free policy loader (posture.policy_loading.load_policy) against the trainer's own
policy, for runs with and without the actor entry in their checkpoint meta, and VLA policy
checkpoints (policy.checkpoint) falling back alike.
"""
import csv
import json
import os
import shutil
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from checkpoint_helpers import files_of, truncate_array_files
from cli_helpers import evaluate_main
from jaxemg.posture import eval_report as R
from jaxemg.posture import evaluation as E
from jaxemg.posture import policy_loading as PL
from jaxemg.rl import checkpoint as ckpt
from jaxemg.rl import runner
from jaxemg.rl.ppo import make_train

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# The tiny run: tests/conftest.py's tiny_posture_run (TINY_POSTURE_RUN: tests/test_evaluate.py's tiny
# run, three iterations with a checkpoint after each), shared with tests/test_evaluate.py.
EVAL = ["--episodes", "2", "--window", "0.4"]


@pytest.fixture(scope="module")
def tiny(tiny_posture_run):
    """(cfg, env, run_dir, final state) of the shared tiny run (read-only: tests copy it first)."""
    return tiny_posture_run


def _copy(run_dir, dest, damage=(3,)):
    shutil.copytree(run_dir, dest)
    for s in damage:
        truncate_array_files(ckpt.step_dir(dest, s))
    return str(dest)


def _cli():
    return evaluate_main()


@pytest.mark.slow
def test_evaluate_falls_back_to_the_newest_readable(tiny, tmp_path, capsys):
    _, _, run_dir, _ = tiny
    bad = _copy(run_dir, tmp_path / "run")
    before = files_of(ckpt.step_dir(bad, 3))
    rc = _cli()([bad, *EVAL, "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 0, err[-3000:]
    lines = err.strip().splitlines()
    assert len(lines) == 2, err
    assert lines[0].startswith(f"checkpoint 3 at {ckpt.step_dir(bad, 3)} is damaged: ")
    assert lines[1] == f"using checkpoint 2 of {bad}, the newest that reads"
    blob = json.loads((tmp_path / "out" / "eval.json").read_text())
    assert blob["checkpoint"] == 2
    # the very numbers of checkpoint 2 of the intact run (same compiled rollout)
    ref = R.run_evaluation(run_dir, E.EvalConfig(episodes=2, window=0.4), checkpoint=2, out_dir=str(tmp_path / "ref"))
    assert blob["results"] == ref["results"]
    # evaluation leaves the damaged checkpoint where and as it was
    assert ckpt.steps(bad) == [1, 2, 3] and files_of(ckpt.step_dir(bad, 3)) == before
    # a named damaged checkpoint does not fall back
    assert _cli()([bad, *EVAL, "--checkpoint", "3", "--out", str(tmp_path / "o3")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"evaluate.py: checkpoint 3 at {ckpt.step_dir(bad, 3)} is damaged: ")


@pytest.mark.slow
def test_evaluate_stops_cleanly_when_none_reads(tiny, tmp_path, capsys):
    bad = _copy(tiny[2], tmp_path / "run", damage=(1, 2, 3))
    assert _cli()([bad, *EVAL, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"evaluate.py: no checkpoint of run {bad!r} reads: all 3 are damaged (steps 3, 2, 1; ")
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_resume_falls_back_sets_aside_and_continues_exactly(tiny, tmp_path):
    cfg, env, run_dir, final = tiny
    bad = _copy(run_dir, tmp_path / "run")
    before = files_of(ckpt.step_dir(bad, 3))
    lines = []
    resumed, _ = runner.train(cfg, env, run_dir=bad, resume=True, log=lines.append)
    moved = os.path.join(bad, ckpt.DAMAGED_DIR, "3")
    assert lines[0].startswith(f"checkpoint 3 at {ckpt.step_dir(bad, 3)} is damaged: ")
    assert lines[1] == f"using checkpoint 2 of {bad}, the newest that reads"
    assert lines[2] == f"moved damaged checkpoint 3 to {moved} (kept; this run will save step 3 afresh)"
    assert lines[3].startswith(f"resumed {bad} at iteration 2 ")
    # the damaged checkpoint is kept byte for byte; step 3 is saved afresh
    assert files_of(moved) == before and ckpt.steps(bad) == [1, 2, 3]
    # resuming from 2 continues exactly as the uninterrupted run: the same state at iteration 3
    for a, b in zip(jax.tree.leaves(final), jax.tree.leaves(resumed)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    back, _ = ckpt.restore(bad, final, warn=None)
    np.testing.assert_array_equal(np.asarray(back.actor_params["params"]["loc"]["kernel"]),
                                  np.asarray(final.actor_params["params"]["loc"]["kernel"]))
    with open(os.path.join(bad, "metrics.csv")) as f:
        assert [r["iteration"] for r in csv.DictReader(f)] == ["1.0", "2.0", "3.0"]


@pytest.mark.slow
def test_train_cli_resume_stops_cleanly_when_none_reads(tiny, tmp_path):
    bad = _copy(tiny[2], tmp_path / "run", damage=(1, 2, 3))
    r = subprocess.run([sys.executable, "train.py", "--resume", bad], cwd=ROOT, capture_output=True, text=True,
                       timeout=300, env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert r.returncode == 2, r.stderr[-3000:]
    assert "Traceback" not in r.stderr
    damaged = [ln for ln in r.stderr.splitlines() if "damaged" in ln]
    assert damaged == [ln for ln in r.stderr.splitlines() if ln.startswith("train.py: no checkpoint of run")]
    assert len(damaged) == 1 and "all 3 are damaged" in damaged[0]
    assert sorted(os.listdir(os.path.join(bad, "checkpoints"))) == ["1", "2", "3"]  # nothing moved or deleted


# ---------------------------------------------------------------------------- load_policy
def _obs(env, n=64):
    return np.random.default_rng(0).normal(size=(n, env.observation_size)).astype(np.float32) * 2


@pytest.mark.slow
def test_load_policy_is_the_trainers_policy_without_a_trainer(tiny):
    cfg, env, run_dir, final = tiny
    loaded = PL.load_policy(run_dir)
    assert loaded.step == 3 and loaded.config == cfg
    assert loaded.meta["actor"]["hidden"] == [16] and loaded.spec.obs_size == env.observation_size
    trainer = make_train(env, cfg.ppo)
    obs = _obs(env)
    want = np.asarray(jax.jit(trainer.policy_fn(final))(obs))
    np.testing.assert_array_equal(np.asarray(jax.jit(loaded.policy)(obs)), want)
    assert PL.load_policy(run_dir, 1).step == 1


def _rewrite_meta(run_dir, step, edit):
    path = os.path.join(ckpt.step_dir(run_dir, step), "meta", "metadata")
    with open(path) as f:
        meta = json.load(f)
    edit(meta)
    with open(path, "w") as f:
        json.dump(meta, f)


@pytest.mark.slow
def test_runs_without_the_actor_entry_load_or_name_what_is_missing(tiny, tmp_path):
    cfg, env, run_dir, final = tiny
    old = _copy(run_dir, tmp_path / "old", damage=())
    _rewrite_meta(old, 3, lambda m: m.pop("actor"))
    loaded = PL.load_policy(old)
    assert "actor" not in loaded.meta and loaded.spec == PL.load_policy(run_dir).spec
    obs = _obs(env)
    np.testing.assert_array_equal(np.asarray(jax.jit(loaded.policy)(obs)),
                                  np.asarray(jax.jit(make_train(env, cfg.ppo).policy_fn(final))(obs)))
    _rewrite_meta(old, 3, lambda m: m["config"]["ppo"].pop("actor_hidden"))
    with pytest.raises(PL.RunError, match=r"checkpoint 3 of .* has no 'actor' entry in its meta .* lacks "
                                          r"config\.ppo\.actor_hidden, so its actor network is unknown"):
        PL.load_policy(old)


# ---------------------------------------------------------------------------- VLA policy checkpoints
@pytest.mark.slow
def test_policy_checkpoints_fall_back_and_resume_sets_aside(tmp_path):
    from jaxemg.policy import checkpoint as PC
    from jaxemg.policy import model as M
    from jaxemg.policy.config import PolicyConfig

    pcfg = PolicyConfig()
    shapes = M.param_shapes(pcfg, False)
    rng = np.random.default_rng(0)
    for step in (1, 2):
        params = jax.tree.map(lambda s: jnp.asarray(rng.normal(size=s.shape), s.dtype), shapes)
        train = {"opt_state": {"mu": jnp.full((257,), float(step))}, "rng": jax.random.PRNGKey(step)}
        PC.save(tmp_path, step, pcfg, 1, params, M.identity_stats(pcfg), {"step": step}, train_state=train)
    truncate_array_files(ckpt.step_dir(tmp_path, 2))
    lines = []
    _, stage, back, _, meta = PC.restore(tmp_path, warn=lines.append)
    assert meta["step"] == 1 and stage == 1 and len(lines) == 2
    assert lines[0].startswith(f"checkpoint 2 at {ckpt.step_dir(tmp_path, 2)} is damaged: ")
    # the resume reader reads the same checkpoint and moves the damaged one aside (kept)
    like = {"opt_state": {"mu": jnp.zeros((257,))}, "rng": jax.random.PRNGKey(0)}
    moves = []
    train = PC.restore_train_state(tmp_path, like, warn=moves.append)
    np.testing.assert_array_equal(np.asarray(train["opt_state"]["mu"]), 1.0)
    np.testing.assert_array_equal(np.asarray(train["rng"]), np.asarray(jax.random.PRNGKey(1)))
    assert len(moves) == 1 and moves[0].startswith("moved damaged checkpoint 2 to ")
    assert ckpt.steps(tmp_path) == [1] and os.path.isdir(os.path.join(tmp_path, ckpt.DAMAGED_DIR, "2"))
    with pytest.raises(ckpt.NoReadableCheckpoint):
        truncate_array_files(ckpt.step_dir(tmp_path, 1))
        PC.restore(tmp_path)
