"""python -m jaxemg.export.sim2sim: end to end on a tiny export without importing JAX, well-formed
outputs, the rule-switch harness succeeding where the geometry says it must, and consistency with
the training env: the numpy observation built from MuJoCo state equals PostureEnv's actor
observation, and one control step (controller targets + model.xml + substeps) reproduces
PostureEnv.step's physics."""
import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

pytest.importorskip("onnxruntime")

from export_helpers import make_tiny_run  # noqa: E402
from jaxemg import config as C  # noqa: E402
from jaxemg.export import exporter, runtime, sim2sim  # noqa: E402
from jaxemg.posture import tasks  # noqa: E402
from jaxemg.posture.env import PostureEnv  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHORT = ["--episodes", "2", "--shift-time", "0.2", "--window", "0.3"]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    base = tmp_path_factory.mktemp("sim2sim")
    run = make_tiny_run(str(base / "run"))
    manifest, out = exporter.export_run(run.run_dir, str(base / "export"), log=lambda *_: None)
    return run, manifest, out


def _check_blob(blob, episodes, method):
    assert blob["method"] == method and blob["protocol"]["episodes"] == episodes
    assert [s["name"] for s in blob["settings"]] == list(blob["results"]) == ["0->30", "0->60", "0->75"]
    for c in blob["results"].values():
        assert c["episodes"] == episodes and len(c["per_episode"]["success"]) == episodes
        for key in ("success", "fall", "reachable_end", "mode_ok_end"):
            r = c[key]
            assert r["n"] == episodes and 0 <= r["lo"] <= r["rate"] <= r["hi"] <= 1
    lines = blob["markdown"].splitlines()
    assert sum(line.startswith("| 0->") for line in lines) == 3


@pytest.mark.slow
def test_cli_end_to_end_without_jax(tiny, tmp_path):
    _, _, out = tiny
    res = str(tmp_path / "s2s.json")
    code = ("import sys\n"
            "from jaxemg.export import sim2sim\n"
            f"rc = sim2sim.main([{out!r}, '--out', {res!r}, *{SHORT!r}])\n"
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('jax', 'jaxlib', 'flax', 'mujoco_mjx'))\n"
            "assert not bad, bad\n"
            "sys.exit(rc)\n")
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "| 0->30 cm |" in r.stdout and f"wrote {res}" in r.stdout
    blob = json.load(open(res))
    _check_blob(blob, 2, "policy")
    assert blob["runtime"] == "onnx" and blob["protocol"]["rollout_steps"] == 25
    assert blob["source"]["checkpoint"] == 3


def test_numpy_runtime_and_errors(tiny, tmp_path, capsys):
    _, _, out = tiny
    blob = sim2sim.run(out, episodes=2, shift_time=0.2, window=0.3, runtime="numpy", log=lambda *_: None)
    _check_blob(blob, 2, "policy")
    missing = str(tmp_path / "nothing")
    assert sim2sim.main([missing]) == 2
    assert missing in capsys.readouterr().err
    assert sim2sim.main([str(tmp_path)]) == 2  # a directory without deploy.json
    assert "no manifest" in capsys.readouterr().err


def test_rule_switch_harness_succeeds_where_geometry_says(tiny):
    """From crouch with the stance-offset target (0.33-0.37 m ahead, 0.18-0.22 m aside of the base,
    i.e. <= 0.41 m horizontally from the shoulder), the rule stands up after every shift and reaches
    the 0.35 / 0.65 / 0.80 m targets from stand: all succeed; no posture control (the crouch kept)
    would fail. A start in stand keeps the rule's answer."""
    _, m, out = tiny
    if m.eval_protocol["target_ahead"] != 0.35 or m.eval_protocol["target_lateral"] != 0.20:
        pytest.skip("geometry below assumes the paper's stance offset (0.35, 0.20)")
    for init in ("crouch", "stand"):
        blob = sim2sim.run(out, episodes=2, method="rule_switch", initial_mode=init, log=lambda *_: None)
        _check_blob(blob, 2, "rule_switch")
        for name, c in blob["results"].items():
            assert c["success"]["k"] == 2 and c["fall"]["k"] == 0, (init, name, c)


def _f64(state):
    """float64 (time, qpos, qvel, act, qacc_warmstart) of a C-MuJoCo backend state, bit exact."""
    x = np.ascontiguousarray(np.asarray(state.exact)).view(np.float64)
    nq, nv = state.qpos.shape[-1], state.qvel.shape[-1]
    na = state.act.shape[-1]
    return np.split(x, np.cumsum([1, nq, nv, na]))


@pytest.mark.slow
def test_observation_and_step_match_the_env(tiny):
    """PostureEnv (the run's env, randomization off, C MuJoCo) vs sim2sim's numpy path: for 12 steps
    of random actions (switch flipping, so the blend is fractional), the observation rebuilt from
    (qpos, qvel) equals env.obs to 1e-5, and stepping model.xml with the controller's leg targets
    reproduces the env's next physics state."""
    run, m, out = tiny
    cfg = C.apply_overrides(run.cfg, ["env.randomization.enabled=false"])
    env = PostureEnv(cfg.env)
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    model = mujoco.MjModel.from_xml_path(os.path.join(out, "model.xml"))
    data = mujoco.MjData(model)
    layout = sim2sim.Layout.from_manifest(m)
    ctrl = runtime.PostureController(m, batch=1)
    rng = np.random.default_rng(0)
    state = reset(jax.random.PRNGKey(5))
    fractional = False
    for k in range(12):
        info = state.info
        _, qpos, qvel, _, _ = _f64(state.physics)
        ctrl.set_state(info.blend, np.asarray(info.last_action)[None], info.mode)
        target = np.asarray(info.target.position(info.step), np.float64)[None]
        obs = sim2sim.observe(ctrl, layout, qpos[None], qvel[None], target, np.asarray(info.stance_goal)[None])
        np.testing.assert_allclose(obs[0], np.asarray(state.obs), atol=1e-5, rtol=0, err_msg=f"step {k}")
        fractional |= 0.0 < float(info.blend) < 1.0
        # one step: the env's vs the controller's targets through model.xml
        a = rng.normal(size=13).astype(np.float32)
        a[12] = 1.0 if (k // 4) % 2 == 0 else -1.0
        nxt = step(state, jnp.asarray(a))
        o = ctrl.apply(a[None])
        assert abs(float(o.blend[0]) - float(nxt.info.blend)) < 1e-7 and int(o.mode[0]) == int(nxt.info.mode)
        t, qp, qv, act, ws = _f64(state.physics)
        data.time, data.qpos[:], data.qvel[:], data.qacc_warmstart[:] = t[0], qp, qv, ws
        data.ctrl[layout.legs_u] = o.targets_mujoco[0]
        data.ctrl[layout.arm_u] = np.asarray(tasks.arm_target(nxt.info.arm, info.step))
        data.ctrl[layout.fingers_u] = 0.0
        mujoco.mj_step(model, data, nstep=m.control["n_substeps"])
        _, qp1, qv1, _, _ = _f64(nxt.physics)
        np.testing.assert_allclose(data.qpos, qp1, atol=1e-6, rtol=0, err_msg=f"step {k}")
        np.testing.assert_allclose(data.qvel, qv1, atol=1e-4, rtol=0, err_msg=f"step {k}")
        state = nxt
    assert fractional


@pytest.mark.slow
def test_variants_edit_the_simulated_model_and_pair_the_methods(tiny, tmp_path, monkeypatch, capsys):
    """sim2sim_variants: the nominal variant gives exactly sim2sim's own results (same episodes);
    a variant's edit reaches the model that is simulated (20x leg damping, priority-2 soft feet);
    policy and rule switch share episodes (the paired counts match the per-episode flags); a bad
    variant name is a one-line error (exit 2) before anything runs."""
    from jaxemg.export import sim2sim_variants as SV

    _, _, out = tiny
    short = dict(episodes=2, seed=4)
    seen = []
    real = sim2sim.simulate

    def spy(model, *a, **k):
        seen.append((float(model.dof_damping[6]), int(model.geom_priority.max())))
        return real(model, *a, **k)

    monkeypatch.setattr(sim2sim, "simulate", spy)
    blob = SV.run_variants(out, "nominal,combined_menagerie", **short, log=lambda *_: None)
    plain = sim2sim.run(out, **short, log=lambda *_: None)
    assert blob["variants"]["nominal"]["results"]["policy"] == plain["results"]
    d0 = seen[0][0]
    assert [s[0] for s in seen] == [d0, d0, 2.0, 2.0, d0] and d0 != 2.0
    assert [s[1] for s in seen] == [1, 1, 2, 2, 1]        # the floor's priority 1; Menagerie's feet 2
    assert [r["variant"] for r in blob["rows"]] == ["nominal"] * 3 + ["combined_menagerie"] * 3
    for r in blob["rows"]:
        res = blob["variants"][r["variant"]]["results"]
        x = np.asarray(res["policy"][r["setting"]]["per_episode"]["success"], bool)
        y = np.asarray(res["rule_switch"][r["setting"]]["per_episode"]["success"], bool)
        assert r["policy_vs_rule"]["policy_only"] == int((x & ~y).sum())
        assert r["policy_vs_rule"]["rule_switch_only"] == int((~x & y).sum())
    assert "| combined_menagerie | 0->75 cm |" in blob["markdown"]
    assert SV.main([out, "--robot-variants", "nominal,no_such_robot", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "no_such_robot" in err and len(err.strip().splitlines()) == 1
    assert not os.path.exists(tmp_path / "sim2sim_variants.json")

