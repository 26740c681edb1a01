"""python -m jaxemg.export: ONNX graph and numpy runtime against the JAX policy (normalizer folded in,
clips exercised), the manifest (contents, round trip, rejection naming the key), SDK joint order,
model.xml = the training model, the runtime importing without JAX, and CLI errors."""
import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")

from export_helpers import make_tiny_run, random_observations  # noqa: E402
from jaxemg.export import exporter, onnx_graph, runtime  # noqa: E402
from jaxemg.export.__main__ import main as export_main  # noqa: E402
from jaxemg.export.manifest import Manifest, ManifestError  # noqa: E402
from jaxemg.posture import observations as obs_layout  # noqa: E402
from jaxemg.rl import normalizer as N  # noqa: E402
from jaxemg.rl.networks import Actor  # noqa: E402
from jaxemg.robot import joint_order  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TOL = 1e-5
OBS = obs_layout.ACTOR_SIZE


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    base = tmp_path_factory.mktemp("export")
    run = make_tiny_run(str(base / "run"))
    manifest, out = exporter.export_run(run.run_dir, str(base / "export"), log=lambda *_: None)
    return run, manifest, out


def _jax_reference(run, obs):
    """(residuals (n, 12), switch logit (n,)) of the trained actor, as training/evaluation apply it."""
    action = np.asarray(run.trainer.policy_fn(run.state, deterministic=True)(jnp.asarray(obs)))
    z = N.normalize(run.state.obs_stats, jnp.asarray(obs), clip=run.cfg.ppo.obs_clip)
    logit = np.asarray(run.trainer.actor.apply(run.state.actor_params, z).switch_logit)
    return action, logit


@pytest.mark.slow
def test_onnx_and_numpy_runtime_match_jax_policy(tiny):
    run, m, out = tiny
    obs = random_observations(run.state, 1000)
    action, logit = _jax_reference(run, obs)
    z = np.asarray(N.normalize(run.state.obs_stats, jnp.asarray(obs), clip=None))
    # the test really exercises the folded normalizer and both clips
    assert np.mean(np.abs(z) > run.cfg.ppo.obs_clip) > 0.05
    assert 0.2 < np.mean(np.abs(action[:, :12]) == 1.0) < 0.9
    assert 0.2 < np.mean(logit > 0) < 0.8
    for policy in (runtime.OnnxPolicy(os.path.join(out, "policy.onnx")),
                   runtime.PolicyWeights.load(os.path.join(out, "policy_weights.npz"))):
        o = policy(obs)
        assert o.residuals.shape == (1000, 12) and o.switch_prob.shape == (1000, 1) and o.residuals.dtype == np.float32
        np.testing.assert_allclose(o.residuals, action[:, :12], rtol=0, atol=TOL)
        np.testing.assert_allclose(o.switch_logit[:, 0], logit, rtol=0, atol=TOL)
        np.testing.assert_allclose(o.switch_prob[:, 0], np.asarray(jax.nn.sigmoid(logit)), rtol=0, atol=TOL)
        clear = np.abs(logit) > 1e-4
        np.testing.assert_array_equal(np.where(o.switch_prob[clear, 0] > 0.5, 1.0, -1.0), action[clear, 12])
        one = policy(obs[0])  # unbatched call
        np.testing.assert_allclose(one.residuals, o.residuals[0], atol=1e-6)


@pytest.mark.parametrize("activation", ["elu", "swish", "tanh", "relu"])
@pytest.mark.slow
def test_graph_lowering_of_every_activation(activation):
    """Two hidden layers, every supported activation: ONNX = numpy = flax Actor on normalized obs."""
    import onnxruntime as ort

    actor = Actor(hidden=(24, 8), activation=activation)
    params = actor.init(jax.random.PRNGKey(3), jnp.zeros((1, OBS)))
    params = jax.tree.map(lambda x: x * 3.0, params)
    rng = np.random.default_rng(1)
    stats = N.update(N.init(OBS), (rng.normal(size=(64, OBS)) * 2 + 1).astype(np.float32))
    w = exporter.weights_from_flax(params, stats.mean, stats.var, 5.0, activation)
    obs = (rng.normal(size=(200, OBS)) * 6).astype(np.float32)
    ref = actor.apply(params, N.normalize(stats, jnp.asarray(obs), clip=5.0))
    sess = ort.InferenceSession(onnx_graph.build(w).SerializeToString(), providers=["CPUExecutionProvider"])
    res, prob, logit = sess.run(None, {"obs": obs})
    for r, lg in ((res, logit), (w(obs).residuals, w(obs).switch_logit)):
        np.testing.assert_allclose(r, np.clip(np.asarray(ref.loc), -1, 1), atol=TOL, rtol=0)
        np.testing.assert_allclose(lg[:, 0], np.asarray(ref.switch_logit), atol=TOL, rtol=0)
    np.testing.assert_allclose(prob[:, 0], np.asarray(jax.nn.sigmoid(ref.switch_logit)), atol=TOL, rtol=0)


def test_onnx_graph_interface(tiny):
    import onnx

    _, m, out = tiny
    model = onnx.load(os.path.join(out, "policy.onnx"))
    onnx.checker.check_model(model, full_check=True)
    assert [o.version for o in model.opset_import if o.domain in ("", "ai.onnx")] == [17]
    (inp,) = model.graph.input
    dims = [d.dim_param or d.dim_value for d in inp.type.tensor_type.shape.dim]
    assert inp.name == "obs" and dims == ["batch", OBS]
    outs = {o.name: [d.dim_param or d.dim_value for d in o.type.tensor_type.shape.dim] for o in model.graph.output}
    assert outs == {"residuals": ["batch", 12], "switch_prob": ["batch", 1], "switch_logit": ["batch", 1]}
    assert {"Sub", "Div", "Clip", "MatMul", "Elu", "Sigmoid"} <= {n.op_type for n in model.graph.node}


def test_manifest_contents(tiny):
    run, m, out = tiny
    info, cfg = run.env.info, run.cfg.env
    assert m.files["policy_onnx"] == "policy.onnx" and m.source["checkpoint"] == 3
    assert m.source["run_dir"] == os.path.abspath(run.run_dir)
    assert [(f["name"], f["size"]) for f in m.observation["fields"]] == list(obs_layout.ACTOR_LAYOUT)
    assert m.obs_slices() == obs_layout.slices()
    assert m.joints["mujoco_to_sdk"] == joint_order.MUJOCO_TO_SDK.tolist()
    assert m.joints["sdk_order"] == list(joint_order.SDK_JOINT_NAMES)
    for i, mode in enumerate(("stand", "crouch")):
        np.testing.assert_array_equal(m.leg("modes.nominal", mode), info.nominal[i])
        np.testing.assert_array_equal(m.leg("modes.targets", mode), info.targets[i])
        np.testing.assert_array_equal(m.leg("modes.targets", i, "sdk"), joint_order.mujoco_to_sdk(info.targets[i]))
    np.testing.assert_array_equal(np.float32(m.modes["heights"]), info.heights)
    np.testing.assert_array_equal(np.float32(m.policy["normalizer"]["mean"]), run.state.obs_stats.mean)
    assert m.action["residual_scale"] == cfg.action.residual_scale
    assert m.action["mode_transition_time"] == cfg.action.mode_transition_time
    assert m.control["ctrl_dt"] == cfg.physics.ctrl_dt and m.control["n_substeps"] == cfg.physics.n_substeps
    assert m.servos["leg_kp"] == cfg.physics.leg_kp and m.modes["crouch_below"] == cfg.crouch_below
    from jaxemg.posture.evaluation import EvalConfig
    ec = EvalConfig()
    assert m.eval_protocol["window"] == ec.window and m.eval_protocol["height_tol"] == ec.height_tol
    assert m.eval_protocol["initial_mode"] == ("stand", "crouch")[ec.initial_mode]
    assert [s["name"] for s in m.eval_protocol["settings"]] == [s.name for s in ec.settings]
    Manifest.load(out, verify_files=True)  # hashes match the files


def test_manifest_round_trip_and_bad_manifests_rejected(tiny, tmp_path):
    _, m, out = tiny
    m.save(str(tmp_path))
    again = Manifest.load(str(tmp_path / "deploy.json"))
    assert again == m and again.to_dict() == json.load(open(os.path.join(out, "deploy.json")))

    def broken(edit):
        d = json.load(open(os.path.join(out, "deploy.json")))
        edit(d)
        p = tmp_path / "bad.json"
        p.write_text(json.dumps(d))
        return str(p)

    with pytest.raises(ManifestError, match=r"key 'modes\.targets\.crouch\.sdk' is missing"):
        Manifest.load(broken(lambda d: d["modes"]["targets"]["crouch"].pop("sdk")))
    with pytest.raises(ManifestError, match=r"key 'joints\.mujoco_to_sdk' must be a permutation"):
        Manifest.load(broken(lambda d: d["joints"].__setitem__("mujoco_to_sdk", [0] * 12)))
    with pytest.raises(ManifestError, match=r"key 'action\.residual_scale' must be a finite number > 0"):
        Manifest.load(broken(lambda d: d["action"].__setitem__("residual_scale", "0.3")))
    with pytest.raises(ManifestError, match=r"key 'modes\.nominal\.stand\.sdk' is not"):
        Manifest.load(broken(lambda d: d["modes"]["nominal"]["stand"]["sdk"].reverse()))
    with pytest.raises(ManifestError, match=r"key 'format_version' must be one of \[1\]"):
        Manifest.load(broken(lambda d: d.__setitem__("format_version", 2)))
    with pytest.raises(ManifestError, match="observation.fields"):
        Manifest.load(broken(lambda d: d["observation"]["fields"][2].__setitem__("offset", 7)))
    # a policy file changed after export is caught by its hash
    bad_dir = tmp_path / "tampered"
    bad_dir.mkdir()
    for f in ("deploy.json", "policy.onnx", "policy_weights.npz", "model.xml"):
        (bad_dir / f).write_bytes(open(os.path.join(out, f), "rb").read())
    with open(bad_dir / "policy.onnx", "ab") as f:
        f.write(b"\0")
    with pytest.raises(ManifestError, match=r"files\.policy_onnx: sha256"):
        Manifest.load(str(bad_dir), verify_files=True)


def test_controller_targets_in_sdk_order_and_env_rules(tiny):
    run, m, out = tiny
    ctrl = runtime.PostureController.from_dir(out, runtime="numpy", batch=64)
    ctrl.reset(np.arange(64) % 2)
    rng = np.random.default_rng(0)
    info, cfg = run.env.info, run.cfg.env
    blend = (np.arange(64) % 2).astype(np.float32)
    for _ in range(5):
        a = rng.normal(size=(64, 13)).astype(np.float32) * 1.5
        o = ctrl.apply(a)
        np.testing.assert_array_equal(o.targets_sdk, o.targets_mujoco[:, joint_order.MUJOCO_TO_SDK])
        np.testing.assert_array_equal(joint_order.sdk_to_mujoco(o.targets_sdk), o.targets_mujoco)
        # PostureEnv.step's rules on the nominal robot (float64 reference)
        mode = a[:, 12] > cfg.action.switch_threshold
        rate = cfg.physics.ctrl_dt / cfg.action.mode_transition_time
        blend = blend + np.clip(mode - blend, -rate, rate)
        t = info.targets[0] * (1 - blend[:, None]) + info.targets[1] * blend[:, None]
        ref = np.clip(t + cfg.action.residual_scale * np.clip(a[:, :12], -1, 1), info.leg_range[:, 0],
                      info.leg_range[:, 1])
        np.testing.assert_allclose(o.targets_mujoco, ref, atol=1e-6)
        np.testing.assert_allclose(o.blend, blend, atol=1e-6)
        assert np.array_equal(o.mode, mode.astype(int))
        np.testing.assert_array_equal(o.action[:, :12], np.clip(a[:, :12], -1, 1))
    # observations from SDK-ordered joint readings equal those from MuJoCo-ordered ones
    q, dq = rng.normal(size=(64, 12)), rng.normal(size=(64, 12))
    kw = dict(gravity=np.tile([0.0, 0.0, -1.0], (64, 1)), gyro=rng.normal(size=(64, 3)),
              arm_pos=rng.normal(size=(64, 6)), target=rng.normal(size=(64, 3)), target_height=rng.normal(size=64))
    a = ctrl.observation(leg_pos=q, leg_vel=dq, **kw)
    b = ctrl.observation(leg_pos=joint_order.mujoco_to_sdk(q), leg_vel=joint_order.mujoco_to_sdk(dq), order="sdk", **kw)
    np.testing.assert_array_equal(a, b)
    s = m.obs_slices()
    np.testing.assert_allclose(a[:, s["leg_pos"]], q - ctrl.nominal_pose(), atol=1e-6)
    np.testing.assert_array_equal(a[:, s["mode"]][:, 0], ctrl.blend)
    # a single robot: unbatched shapes
    one = runtime.PostureController.from_dir(out, runtime="onnx")
    one.reset("crouch")
    obs = one.observation(gravity=[0, 0, -1], gyro=np.zeros(3), leg_pos=info.nominal[1], leg_vel=np.zeros(12),
                          arm_pos=info.arm_stow, target=[0.3, 0.2, -0.1], target_height=0.08)
    assert obs[s["target_height"]][0] == np.float32(0.08) and obs[s["stance_mode"]][0] == 1.0  # h*: crouch
    hi = one.observation(gravity=[0, 0, -1], gyro=np.zeros(3), leg_pos=info.nominal[1], leg_vel=np.zeros(12),
                         arm_pos=info.arm_stow, target=[0.3, 0.2, 0.2], target_height=0.35)
    assert hi[s["stance_mode"]][0] == 0.0  # stand at 0.35 m (rule: crouch below 0.30 m)
    forced = one.observation(gravity=[0, 0, -1], gyro=np.zeros(3), leg_pos=info.nominal[1], leg_vel=np.zeros(12),
                             arm_pos=info.arm_stow, target=[0.3, 0.2, 0.2], target_height=0.35, stance_mode=1.0)
    assert forced[s["stance_mode"]][0] == 1.0
    with pytest.raises(ValueError, match="target_height"):
        one.observation(gravity=[0, 0, -1], gyro=np.zeros(3), leg_pos=info.nominal[1], leg_vel=np.zeros(12),
                        arm_pos=info.arm_stow, target=[0.3, 0.2, -0.1])
    assert obs.shape == (58,) and np.all(obs[s["leg_pos"]] == 0) and obs[s["last_action"]][12] == 1.0
    out1 = one.act(obs)
    assert out1.targets_mujoco.shape == (12,) and out1.targets_sdk.shape == (12,) and np.ndim(out1.switch_prob) == 0


def test_model_xml_is_the_training_model(tiny):
    run, m, out = tiny
    a, b = run.env.mj_model, mujoco.MjModel.from_xml_path(os.path.join(out, "model.xml"))
    for f in ("body_mass", "body_inertia", "body_pos", "body_quat", "body_ipos", "body_iquat", "jnt_range",
              "jnt_axis", "dof_damping", "dof_armature", "dof_frictionloss", "actuator_gainprm", "actuator_biasprm",
              "actuator_forcerange", "actuator_ctrlrange", "geom_friction", "geom_priority", "geom_contype",
              "geom_conaffinity", "body_mocapid", "qpos0"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    hit = a.geom_contype != 0  # colliding geoms exactly; MuJoCo's XML writer rounds visual capsules to 6 digits
    np.testing.assert_array_equal(a.geom_size[hit], b.geom_size[hit])
    np.testing.assert_array_equal(a.geom_pos[hit], b.geom_pos[hit])
    for f in ("timestep", "iterations", "ls_iterations", "integrator", "cone", "disableflags", "gravity"):
        np.testing.assert_array_equal(getattr(a.opt, f), getattr(b.opt, f), err_msg=f)
    assert m.control["timestep"] == b.opt.timestep


def test_runtime_imports_without_jax(tiny):
    _, _, out = tiny
    code = ("import sys, numpy as np\n"
            "from jaxemg.export import runtime, manifest\n"
            "import jaxemg.stats\n"
            f"c = runtime.PostureController.from_dir({out!r}, runtime='numpy')\n"
            f"o = c.act(np.zeros({OBS}, np.float32))\n"
            "assert o.targets_sdk.shape == (12,)\n"
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('jax', 'jaxlib', 'flax', 'mujoco', 'onnx'))\n"
            "assert not bad, bad\n")
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]


def test_cli_exports_and_errors_name_the_path(tiny, tmp_path, capsys):
    run, _, _ = tiny
    out = tmp_path / "cli_export"
    assert export_main([run.run_dir, "--out", str(out)]) == 0
    assert sorted(os.listdir(out)) == ["deploy.json", "model.xml", "policy.onnx", "policy_weights.npz"]
    missing = str(tmp_path / "no_such_run")
    assert export_main([missing, "--out", str(tmp_path / "x")]) == 2
    assert missing in capsys.readouterr().err
    empty = tmp_path / "no_ckpt"
    empty.mkdir()
    (empty / "config.json").write_text(open(os.path.join(run.run_dir, "config.json")).read())
    assert export_main([str(empty), "--out", str(tmp_path / "y")]) == 2
    err = capsys.readouterr().err
    assert "no checkpoints" in err and str(empty) in err
    assert export_main([run.run_dir, "--checkpoint", "99", "--out", str(tmp_path / "z")]) == 2
    assert "no checkpoint 99" in capsys.readouterr().err
    assert not os.path.exists(tmp_path / "x") and not os.path.exists(tmp_path / "y")


def test_missing_onnx_is_one_line(tmp_path):
    """Without onnx importable, the export CLI names the missing module and the install in one
    line (exit 2, no traceback)."""
    code = ("import sys; sys.modules['onnx'] = None\n"
            "from jaxemg.export.__main__ import main\n"
            f"sys.exit(main([{str(tmp_path)!r}]))")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, r.stderr[-2000:]
    assert "Traceback" not in r.stderr and "onnx" in r.stderr and "pip install -e ." in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
