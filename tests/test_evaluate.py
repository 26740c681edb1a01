"""evaluate.py / jaxemg.posture.evaluation: Wilson intervals, the CLI on a tiny trained run
(reports, three methods x three settings, same seed = same numbers, clear errors), and the
baselines doing what the geometry says on the nominal robot.

Geometry (level base; shoulder 0.182 m above the base origin, 0.02 m ahead; arm reach 0.51 m,
min reach 0.10 m; stand 0.335 m, crouch 0.178 m; the geometry tests place the target 0.305-0.445 m
ahead and 0.115-0.255 m aside (WIDE, wider than the default protocol's stance-offset box
0.35 +- 0.02 / 0.20 +- 0.02), so 0.31-0.50 m horizontally from the shoulder): the 0.05 m (0 cm platform) target is out of
reach from stand and within reach from crouch when it is closer than 0.40 m horizontally; the
0.35 / 0.65 m targets are within reach from stand almost always, the 0.80 m one only when closer
than 0.42 m, and never from crouch. All post-shift targets are >= 0.30 m, so the rule says stand
after every shift: from a stand start the rule switch and no posture control end in the same
mode (they differ in the 0 cm phase and in settle time), from a crouch start no posture control
stays crouched and fails every setting while the rule switch stands up.

The C MuJoCo backend keeps compilation to seconds; the nominal-robot tests disable domain
randomization, which makes every outcome a deterministic function of the target position.
"""
import importlib.util
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxemg import config as C
from jaxemg.posture import eval_report as R
from jaxemg.posture import evaluation as E
from jaxemg.posture import policy_loading as PL
from jaxemg.posture import outcomes as O
from jaxemg.stats import wilson
from jaxemg.posture.env import PostureEnv
from jaxemg.robot.stance import CROUCH, STAND, reachability_for_mode
from jaxemg.posture.train_config import TrainConfig

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# The tiny run: tests/conftest.py's tiny_posture_run (TINY_POSTURE_RUN: tests/test_train.py's tiny
# run (C MuJoCo backend), three iterations with a checkpoint after each, trained without domain
# randomization and the scripted arm (about half the compile time of the env's reset and step);
# shared with tests/test_damaged_runs.py). The CLI test evaluates it with both back on (EVAL_SET:
# evaluate.py's --set changes the evaluation env only).
EVAL_SET = ["env.randomization.enabled=true", "env.arm_motion.enabled=true"]
EPISODES = 3
WIDE = dict(target_ahead=0.375, target_lateral=0.185, target_jitter=0.07)
NOMINAL = 12  # episodes per setting of the nominal-robot tests


def _cli():
    spec = importlib.util.spec_from_file_location("evaluate_cli", os.path.join(ROOT, "evaluate.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


# ---------------------------------------------------------------------------- Wilson
@pytest.mark.parametrize("k, n, lo, hi", [
    (8, 10, 0.4902, 0.9433), (0, 10, 0.0, 0.2775), (10, 10, 0.7225, 1.0), (5, 10, 0.2366, 0.7634),
    (1, 1, 0.2065, 1.0), (50, 100, 0.4038, 0.5962), (95, 100, 0.8882, 0.9785)])
def test_wilson_known_values(k, n, lo, hi):
    a, b = wilson(k, n)
    assert a == pytest.approx(lo, abs=6e-5) and b == pytest.approx(hi, abs=6e-5)
    # symmetric in successes / failures
    a2, b2 = wilson(n - k, n)
    assert a2 == pytest.approx(1 - b, abs=1e-12) and b2 == pytest.approx(1 - a, abs=1e-12)


def test_wilson_edge_cases():
    assert wilson(0, 0) == (0.0, 1.0)
    assert wilson(8, 10, z=2.576)[0] < wilson(8, 10)[0]  # 99% is wider than 95%
    with pytest.raises(ValueError):
        wilson(11, 10)
    r = E.rate(np.array([1, 1, 0, 1, 0, 1, 1, 1, 1, 1], bool))
    assert (r["k"], r["n"], r["rate"]) == (8, 10, 0.8) and r["lo"] == pytest.approx(0.4902, abs=6e-5)


# ---------------------------------------------------------------------------- tiny run + CLI
@pytest.fixture(scope="module")
def tiny_run(tiny_posture_run):
    return tiny_posture_run[2]


@pytest.mark.slow
def test_cli_writes_reports_and_same_seed_same_numbers(tiny_run, tmp_path, capsys):
    """evaluate.py's main (argument parsing, files, printed table) in this process; a second
    evaluation with the same seed gives the very same numbers through the cached compiled
    rollout (the policy's parameters are its inputs: another checkpoint, same executable, other
    actions)."""
    out = tmp_path / "cli"
    sets = [a for kv in EVAL_SET for a in ("--set", kv)]
    rc = _cli().main([tiny_run, "--episodes", str(EPISODES), "--seed", "1", "--out", str(out), *sets])
    printed = capsys.readouterr()
    assert rc == 0, printed.err[-3000:]
    for name in ("eval.json", "eval.md", "learning_curve.png", "success.png"):
        assert (out / name).stat().st_size > 0, name
    blob = json.loads((out / "eval.json").read_text())
    assert blob["checkpoint"] == 3 and blob["command"][:2] == ["evaluate.py", tiny_run]
    assert blob["protocol"]["episodes"] == EPISODES and blob["protocol"]["shift_step"] == 50
    assert blob["config"]["backend"] == "mujoco" and blob["config"]["randomization"] is True
    assert blob["config"]["arm_motion"] is True and blob["overrides"] == EVAL_SET  # the eval env, not the run's:
    run_env = json.loads(open(os.path.join(tiny_run, "config.json")).read())["config"]["env"]
    assert run_env["randomization"]["enabled"] is False and run_env["arm_motion"]["enabled"] is False
    res = blob["results"]
    assert list(res) == ["policy", "rule_switch", "no_posture_control"]
    for m in res:
        assert list(res[m]) == ["0->30", "0->60", "0->75"]
        for cell in res[m].values():
            for key in ("success", "fall", "reachable_end", "mode_ok_end", "reachable_pre_shift"):
                c = cell[key]
                assert c["n"] == EPISODES and 0 <= c["lo"] <= c["rate"] <= c["hi"] <= 1, (m, key, c)
            times = [t for t in cell["per_episode"]["settle_time_s"] if t is not None]
            assert all(0 <= t <= 4.0 for t in times)
            assert len(times) == cell["success"]["k"] == sum(cell["per_episode"]["success"])
    md = (out / "eval.md").read_text()
    assert "| method | 0->30 cm | 0->60 cm | 0->75 cm |" in md and "| rule switch |" in md
    assert "| method | 0->30 cm | 0->60 cm | 0->75 cm |" in printed.out  # the table is printed
    assert f"wrote {out}/eval.json" in printed.out

    # The same seed gives the very same numbers, from the executable the CLI compiled.
    env = PL.load_run(tiny_run, overrides=EVAL_SET)[2]
    rollout = E.compiled_rollout(env, E.EvalConfig().steps(env.dt)[1])
    assert rollout._cache_size() == 1
    again = R.run_evaluation(tiny_run, E.EvalConfig(episodes=EPISODES, seed=1), out_dir=str(tmp_path / "again"),
                             overrides=EVAL_SET)
    assert rollout._cache_size() == 1  # no new compile
    assert again["results"] == res
    # Checkpoint 1 through the same executable: the policy's numbers change, the baselines' (same
    # episodes, no policy) do not.
    first = R.run_evaluation(tiny_run, E.EvalConfig(episodes=EPISODES, seed=1), checkpoint=1,
                             out_dir=str(tmp_path / "first"), overrides=EVAL_SET)
    assert rollout._cache_size() == 1 and first["checkpoint"] == 1
    assert first["results"]["policy"] != res["policy"]
    assert {m: first["results"][m] for m in res if m != "policy"} == {m: res[m] for m in res if m != "policy"}


@pytest.mark.slow
def test_cli_errors_name_the_problem(tiny_run, tmp_path, capsys):
    main = _cli().main

    def err(*argv):
        rc = main(list(argv))
        return rc, capsys.readouterr().err

    rc, msg = err(tiny_run, "--checkpoint", "7")
    assert rc == 2 and "no checkpoint 7" in msg and "[1, 2, 3]" in msg
    rc, msg = err(tiny_run, "--set", "env.physics.backnd=mujoco")
    assert rc == 2 and "backnd" in msg and "did you mean backend" in msg
    rc, msg = err(tiny_run, "--set", "ppo.num_envs=8")
    assert rc == 2 and "only overrides the env" in msg
    rc, msg = err(tiny_run, "--episodes", "0")
    assert rc == 2 and "--episodes" in msg
    empty = tmp_path / "empty"
    empty.mkdir()
    rc, msg = err(str(empty))
    assert rc == 2 and "not a run directory" in msg
    (empty / "config.json").write_text((open(os.path.join(tiny_run, "config.json")).read()))
    rc, msg = err(str(empty))
    assert rc == 2 and "no checkpoints" in msg


# ---------------------------------------------------------------------------- baselines vs geometry
@pytest.fixture(scope="module")
def nominal_env():
    cfg = C.apply_overrides(TrainConfig(), ["env.physics.backend=mujoco", "env.randomization.enabled=false"])
    return PostureEnv(cfg.env)


def _zero_policy(obs):
    return jnp.zeros(13, jnp.float32)


# As a Partial (a pytree function), the baselines' rollout of both start modes is one compiled
# program (evaluation.compiled_rollout); the batch shape and rollout length are the same.
ZERO_POLICY = jax.tree_util.Partial(_zero_policy)


def _predicted(env, out, z, mode):
    """Analytic reachability margin (B,) of target height z from a level base at its start pose."""
    x, y, yaw = out["start_pose"].T
    rel = out["target_xy"] - np.stack([x, y], 1)
    c, s = np.cos(-yaw), np.sin(-yaw)
    z = np.broadcast_to(np.asarray(z, float), x.shape)
    fp = np.stack([c * rel[:, 0] - s * rel[:, 1], s * rel[:, 0] + c * rel[:, 1], z], 1)
    return np.asarray(reachability_for_mode(fp, np.full(len(fp), mode), tuple(env.info.heights)).margin)


def _run(env, initial_mode):
    ecfg = E.EvalConfig(episodes=NOMINAL, seed=3, initial_mode=initial_mode,
                        methods=("rule_switch", "no_posture_control"), **WIDE)
    res, out = E.evaluate(env, ZERO_POLICY, ecfg)
    z_end = np.array([s.platform1 + ecfg.object_height for s in ecfg.settings])[out["setting"]]
    return res, out, z_end


@pytest.mark.slow
def test_first_observation_sees_the_placed_target(nominal_env):
    env = nominal_env
    # NOMINAL episodes, as the geometry tests: the same reset batch, one compiled reset
    ecfg = E.EvalConfig(episodes=NOMINAL, seed=3, methods=("rule_switch",))
    states, methods, settings, episodes = E.episode_batch(env, ecfg)
    assert np.all(np.asarray(states.info.mode) == CROUCH)  # the default start: the 0-cm target's mode
    t = states.info.target
    # Target at the paper's stance offset (d_x, +-d_y) +- jitter in the start footprint frame,
    # the same for an episode in every setting; both sides occur.
    q0 = np.asarray(states.physics.qpos)
    yaw = np.asarray(E.yaw_of_quat(states.physics.qpos[:, 3:7]))
    rel = np.asarray(t.xy) - np.asarray(states.info.start_xy)
    fx = np.cos(yaw) * rel[:, 0] + np.sin(yaw) * rel[:, 1]
    fy = -np.sin(yaw) * rel[:, 0] + np.cos(yaw) * rel[:, 1]
    assert np.all(np.abs(fx - 0.35) <= 0.02 + 1e-5) and np.all(np.abs(np.abs(fy) - 0.20) <= 0.02 + 1e-5)
    assert (fy > 0).any() and (fy < 0).any()
    for e in range(NOMINAL):
        np.testing.assert_allclose(np.asarray(t.xy)[episodes == e], np.asarray(t.xy)[episodes == e][:1].repeat(3, 0),
                                   atol=1e-6)
    np.testing.assert_allclose(q0[:, :2], np.asarray(states.info.start_xy), atol=1e-6)
    np.testing.assert_allclose(np.asarray(t.z0), 0.05, atol=1e-6)
    np.testing.assert_allclose(np.asarray(t.z1), np.repeat([0.35, 0.65, 0.80], NOMINAL), atol=1e-6)
    assert np.all(np.asarray(t.shift_step) == 50)
    # No randomization, no noise: the observed target (base frame) is the placed one.
    q = np.asarray(states.physics.qpos)
    rel = np.concatenate([np.asarray(t.xy), np.full((len(q), 1), 0.05)], 1) - q[:, :3]
    np.testing.assert_allclose(np.asarray(states.obs[:, 50:53]), rel, atol=0.02)  # base ~level at reset


@pytest.mark.slow
def test_baselines_follow_the_geometry_from_stand(nominal_env):
    env = nominal_env
    res, out, z_end = _run(env, STAND)
    rule, none = out["method"] == E.RULE_SWITCH, out["method"] == E.NO_POSTURE_CONTROL
    assert not out["fell"].any()
    # 0 cm phase: out of reach from stand for every target; the rule crouches and reaches the near ones.
    m_stand0, m_crouch0 = _predicted(env, out, 0.05, STAND), _predicted(env, out, 0.05, CROUCH)
    assert np.all(m_stand0 < -0.03)
    assert not out["reachable_pre_shift"][none].any() and np.all(out["mode_pre_shift"][rule] == CROUCH)
    clear = np.abs(m_crouch0) > 0.015
    np.testing.assert_array_equal(out["reachable_pre_shift"][rule & clear], (m_crouch0 > 0)[rule & clear])
    assert 0 < out["reachable_pre_shift"][rule].sum() < rule.sum()
    # After the shift both stand (rule: every target >= 0.30 m); success = reachable from stand.
    assert np.all(out["mode_end"] == STAND)
    m_end = _predicted(env, out, z_end, STAND)
    clear = np.abs(m_end) > 0.015
    np.testing.assert_array_equal(out["success"][clear], (m_end > 0)[clear])  # both methods alike
    ok = {s: res["rule_switch"][s]["success"]["rate"] for s in ("0->30", "0->60", "0->75")}
    assert ok["0->75"] < min(ok["0->30"], ok["0->60"])  # 0.80 m is out of reach for far targets
    # No posture control is already settled when the target moves; the rule first stands up
    # (0.6 s blend) after the shift.
    # (targets clear of the reach boundary: near it, the arm's payload sway flips reachability)
    t_none = out["settle_time"][none & out["success"] & clear]
    t_rule = out["settle_time"][rule & out["success"] & clear]
    assert np.all(t_none == 0.0) and np.all(t_rule >= 0.6) and np.all(t_rule < 2.0)


@pytest.mark.slow
def test_rule_beats_no_posture_control_from_crouch(nominal_env):
    env = nominal_env
    res, out, z_end = _run(env, CROUCH)
    rule, none = out["method"] == E.RULE_SWITCH, out["method"] == E.NO_POSTURE_CONTROL
    assert not out["fell"].any()
    # No posture control stays crouched: off the rule's mode everywhere, and the 0.80 m target
    # is out of the arm's reach from crouch for every target position.
    assert np.all(out["mode_end"][none] == CROUCH) and not out["success"][none].any()
    far = none & (out["setting"] == 2)
    assert np.all(_predicted(env, out, z_end, CROUCH)[far] < 0) and not out["reachable_end"][far].any()
    # The rule stands up after the shift and succeeds wherever stand reaches the target.
    m_end = _predicted(env, out, z_end, STAND)
    clear = rule & (np.abs(m_end) > 0.015)
    np.testing.assert_array_equal(out["success"][clear], (m_end > 0)[clear])
    for s in ("0->30", "0->60", "0->75"):
        assert res["rule_switch"][s]["success"]["k"] > res["no_posture_control"][s]["success"]["k"] == 0, s


# ---------------------------------------------------------------------------- settled judgement
def test_trailing_mean_matches_a_loop():
    x = np.random.default_rng(0).normal(size=(37, 5))
    for n in (1, 4, 25, 50):
        for start in (0, 10, 36, 40):
            ref = np.stack([x[max(0 if t < start else start, t - n + 1): t + 1].mean(0) for t in range(len(x))])
            np.testing.assert_allclose(O.trailing_mean(x, n, start), ref, atol=1e-12)


def test_a_late_push_is_not_a_failure_but_a_sagging_base_is():
    """step_ok averages speed and height error over settle_window: one fast step at the end
    (a push) keeps success; a base 3 cm low for the whole window does not."""
    ecfg = E.EvalConfig(settle_window=0.5)
    T, B = 100, 3
    r = {"fallen": np.zeros((T, B), bool), "reachable": np.ones((T, B), bool), "mode_ok": np.ones((T, B), bool),
         "height_err": np.full((T, B), 0.005), "speed": np.full((T, B), 0.02)}
    r["speed"][-2:, 1] = 0.4      # push in the last 2 steps: mean over 25 steps 0.05
    r["height_err"][-30:, 2] = 0.03  # sagging
    ok = E.step_ok(r, ecfg, 0.02)
    assert ok[-1, 0] and ok[-1, 1] and not ok[-1, 2]
    r["speed"][-25:, 1] = 0.4     # still moving for the whole window: fails
    assert not E.step_ok(r, ecfg, 0.02)[-1, 1]
