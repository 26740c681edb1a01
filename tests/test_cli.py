"""train.py / evaluate.py command lines: config errors are named, help lists fields, bad run
directories exit 2 naming the problem (evaluate.py's reports: tests/test_evaluate.py)."""
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run(*args):
    return subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=600)


def test_train_rejects_unknown_key():
    r = run("train.py", "--set", "env.reward.scales.reech=1")
    assert r.returncode == 2 and "reech" in r.stderr and "did you mean reach" in r.stderr


def test_train_missing_config_file():
    r = run("train.py", "--config", "configs/nope.py")
    assert r.returncode == 2 and "configs/nope.py" in r.stderr


def test_train_help_config_lists_documented_fields():
    r = run("train.py", "--help-config", "--set", "env.episode_length=123")
    assert r.returncode == 0
    assert "env.episode_length = 123" in r.stdout and "env.reward.scales.reach = 3.0  # " in r.stdout


def test_train_rejects_non_train_config(tmp_path):
    path = tmp_path / "envonly.py"
    path.write_text("from jaxemg.posture.config import PostureEnvConfig\nCONFIG = PostureEnvConfig()\n")
    r = run("train.py", "--config", str(path))
    assert r.returncode == 2 and "is not a run config (known: TrainConfig, PolicyTrainConfig)" in r.stderr


def test_train_resume_needs_a_run_dir(tmp_path):
    r = run("train.py", "--resume", str(tmp_path))
    assert r.returncode == 2 and "not a run directory" in r.stderr


def test_gpu_config_loads():
    from jaxemg import config as C
    cfg = C.load_config_file(os.path.join(ROOT, "configs", "posture_gpu.py"))
    assert cfg.env.task == "stance" and cfg.env.reward.scales.stance > 0 and cfg.ppo.num_envs >= 8192


def test_evaluate_missing_run_dir():
    r = run("evaluate.py", "runs/does-not-exist", "--episodes", "2")
    assert r.returncode == 2 and "run directory 'runs/does-not-exist' does not exist" in r.stderr


def test_evaluate_help_lists_options():
    r = run("evaluate.py", "--help")
    assert r.returncode == 0
    for flag in ("--checkpoint", "--episodes", "--seed", "--out", "--set", "--window", "--initial-mode"):
        assert flag in r.stdout, flag


def test_importing_the_env_prints_nothing():
    """mujoco-mjx prints two 'Failed to import warp' lines at import without its optional Warp
    backend; jaxemg imports it quietly (jaxemg/posture/mjx_import.py), brax's path too."""
    r = run("-c", "import jaxemg.posture.env, jaxemg.posture.brax_adapter, jaxemg.cli; "
                   "from jaxemg.posture import mjx_import as m; print('mjx said:', repr(m.IMPORT_OUTPUT))")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert len(lines) == 1 and lines[0].startswith("mjx said:"), r.stdout
    assert "Failed to import" not in r.stderr


def test_run_kinds_dispatch_and_old_runs(tmp_path):
    """train.py and evaluate.py handle every registered kind; config.json's kind decides (a run
    written before kinds were recorded is a posture run); an unknown kind is a one-line error."""
    import importlib.util
    import json

    from jaxemg import cli, config as C

    for script, table in (("train.py", "TRAINERS"), ("evaluate.py", "EVALUATORS")):
        spec = importlib.util.spec_from_file_location(script[:-3], os.path.join(ROOT, script))
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        assert set(getattr(mod, table)) == set(cli.RUN_KINDS), script
    for name, kind in cli.RUN_KINDS.items():
        assert cli.config_kind(kind.config_type()()) == name
    old = tmp_path / "old"
    old.mkdir()
    (old / "config.json").write_text(json.dumps({"type": "x", "config": {}}))
    assert cli.run_kind(str(old)) == "posture"
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "config.json").write_text(json.dumps({"kind": "dance", "config": {}}))
    with pytest.raises(C.ConfigError, match="unknown run kind 'dance'"):
        cli.run_kind(str(bad))
    r = run("evaluate.py", str(bad))
    assert r.returncode == 2 and "unknown run kind 'dance'" in r.stderr and "Traceback" not in r.stderr
