"""Closed-loop trials (jaxemg.trials.rollout) and their evaluation summary (jaxemg.trials.summary)."""
import concurrent.futures as cf
import json
import math

import jax
import numpy as np
import pytest

from jaxemg.policy import checkpoint as PC
from jaxemg.trials import parallel as TP
from jaxemg.trials import summary as EV
from jaxemg.sim import expert as E
from jaxemg.policy import model as M
from jaxemg.trials import rollout as R
from jaxemg.sim import oracle_cues as SC
from jaxemg.sim import task_scene as TS
from jaxemg.policy.config import tiny_config

NO_IMAGES = E.ScriptedExpertConfig(image_size=(0, 0))


def _plan_actions(task: str, seed: int, target: int, settle: int = 5) -> np.ndarray:
    """The scripted expert's (L, 7) actions for moving object ``target`` (index into
    scene.objects, any role) to the container, planned at the reset state."""
    scene = TS.build_task_scene(task, seed)
    import mujoco

    d = mujoco.MjData(scene.model)
    scene.reset(d)
    ex = E.ScriptedExpert(scene, NO_IMAGES, seed)
    q = d.qpos[scene.arm_qpos].copy()
    g = 1.0
    acts = [np.r_[q, g]] * settle
    for q1, g1, _ in ex.plan_pick_place(d, target, scene.container.place_points(1)[0], q):
        acts += [np.r_[a, b] for a, b in ex.segment(q, g, q1, g1)]
        q, g = q1, g1
    return np.asarray(acts, np.float32)


@pytest.mark.slow
def test_expert_replay_succeeds_without_collision_or_false_grasp():
    ep = E.run_episode("banana_to_bowl", 3, NO_IMAGES)
    assert ep.success
    res, rec = R.run_trial(R.ReplayActor(ep.actions), "banana_to_bowl", 3, image_size=(12, 16), record=True)
    assert res.success and not res.collision and not res.false_grasp, res
    assert res.lifted == 1 and res.failure == ""
    # the expert closes the pads around the banana's middle (a grasp aimed beside it is several cm off)
    assert 0.0 < res.close_offset_cm < 2.5
    # the trial stops at the first successful step, which the expert's own tracker also saw
    assert res.steps < ep.length and res.success_time == pytest.approx(res.steps / 30)
    assert ep.first_placed[0] < res.steps
    np.testing.assert_allclose(rec["actions"], ep.actions[:res.steps])
    # chunks of 15, 8 executed each
    assert res.chunks == math.ceil(res.steps / 8)
    # pad_touch: nothing at the start, both pads on the banana (object 0) while it is carried
    touch = rec["pad_touch"]
    assert touch.shape == (res.steps, 2) and (touch[:5] == -1).all()
    both = np.nonzero((touch == 0).all(axis=1))[0]
    assert len(both) > 10 and both[0] > int(np.argmax(ep.actions[:, 6] < 1.0))


def test_hold_fails_at_the_time_budget():
    res, _ = R.run_trial(R.HoldActor(), "bottle_to_basket", 0, R.RolloutConfig(time_budget=1.0), image_size=(12, 16))
    assert not res.success and math.isnan(res.success_time)
    assert res.steps == 30 and not res.collision and not res.false_grasp
    assert res.failure == "missed grasp" and res.lifted == 0 and math.isnan(res.close_offset_cm)


def test_lifted_but_not_released_is_not_placed():
    ep = E.run_episode("banana_to_bowl", 3, NO_IMAGES)
    close = int(np.argmax(ep.actions[:, 6] < 0.5))
    # the expert's actions up to 40 steps after the close (grasped and lifting), then held there
    res, _ = R.run_trial(R.ReplayActor(ep.actions[:close + 40]), "banana_to_bowl", 3,
                         R.RolloutConfig(time_budget=4.0), image_size=(12, 16))
    assert not res.success and res.lifted == 1 and res.failure == "not placed"


@pytest.mark.slow
def test_grasping_a_distractor_is_a_false_grasp_and_a_collision():
    # the first (seed, distractor cube) the expert can reach: plan the pick of it instead of the banana
    for seed in range(10):
        scene = TS.build_task_scene("cluttered_banana_to_bowl", seed)
        for k, o in enumerate(scene.objects):
            if o.role == "distractor" and o.class_name == "cube":
                try:
                    acts = _plan_actions("cluttered_banana_to_bowl", seed, k)
                    break
                except E.ExpertError:
                    continue
        else:
            continue
        break
    res, _ = R.run_trial(R.ReplayActor(acts), "cluttered_banana_to_bowl", seed,
                         R.RolloutConfig(time_budget=len(acts) / 30), image_size=(12, 16))
    assert not res.success
    assert res.false_grasp and res.false_grasp_object == scene.objects[k].body
    # the wrist capsule or a pad touches the cube first
    assert res.collision and res.collision_with.endswith(f"->{scene.objects[k].body}"), res.collision_with
    # the banana was never lifted, and the pads closed far from it
    assert res.failure == "missed grasp" and res.lifted == 0 and res.close_offset_cm > 5.0


def test_arm_link_into_the_table_is_a_collision():
    scene = TS.build_task_scene("banana_to_bowl", 0)
    import mujoco

    d = mujoco.MjData(scene.model)
    scene.reset(d)
    ex = E.ScriptedExpert(scene, NO_IMAGES, 0)
    q0 = d.qpos[scene.arm_qpos].copy()
    # a TCP 2 cm into the table top at the free spot of the pick region farthest from every
    # object and the container: the wrist goes through the table
    things = np.stack([scene.object_center(d, k)[:2] for k in range(len(scene.objects))] + [scene.container.pos[:2]])
    (x0, x1), (y0, y1) = scene.config.pick_region
    grid = np.stack(np.meshgrid(np.linspace(x0, x0 + 0.06, 4), np.linspace(y0 + 0.06, y1 - 0.06, 13)), -1).reshape(-1, 2)
    grid = grid + scene.base_pos[:2]
    xy = grid[np.argmax(np.min(np.linalg.norm(grid[:, None] - things[None], axis=-1), 1))]
    q1 = ex.ik(np.r_[xy, scene.table_top + 0.15], np.pi / 2, q0)   # above the spot, fingers along x
    q2 = ex.ik(np.r_[xy, scene.table_top - 0.02], np.pi / 2, q1)
    above = [np.r_[a, 1.0] for a, _ in ex.segment(q0, 1.0, q1, 1.0)] + [np.r_[q1, 1.0]] * 10
    down = [np.r_[a, 1.0] for a, _ in ex.segment(q1, 1.0, q2, 1.0)] + [np.r_[q2, 1.0]] * 30
    cfg = R.RolloutConfig(time_budget=len(above) / 30)
    res, _ = R.run_trial(R.ReplayActor(np.asarray(above, np.float32)), "banana_to_bowl", 0, cfg, image_size=(12, 16))
    assert not res.collision, res.collision_with
    cfg = R.RolloutConfig(time_budget=(len(above) + len(down)) / 30)
    res, _ = R.run_trial(R.ReplayActor(np.asarray(above + down, np.float32)), "banana_to_bowl", 0, cfg,
                         image_size=(12, 16))
    assert res.collision and res.collision_with.endswith("->table"), res.collision_with


@pytest.mark.slow
def test_checkpoint_actor_is_deterministic_per_seed(tmp_path):
    cfg = tiny_config()
    # Random values of the stage-2 structure instead of M.init_stage2's (tested in
    # test_policy_model; ~5 module inits to compile here). Every leaf random, the zero-initialised
    # final layer and adapters included, so the predicted noise depends on the observation and
    # the cues (with M.init_stage2's zeros it is exactly 0 whatever they are).
    shapes = M.param_shapes(cfg, True)
    leaves, tree = jax.tree_util.tree_flatten(shapes)
    rng = np.random.default_rng(2)
    params = jax.tree_util.tree_unflatten(tree, [(0.3 * rng.standard_normal(s.shape)).astype(s.dtype) for s in leaves])
    PC.save(tmp_path, 0, cfg, 2, params, M.identity_stats(cfg), {"step": 0})
    actor = R.CheckpointActor(str(tmp_path))
    assert actor.needs_cues and actor.image_size == (16, 16)
    rcfg = R.RolloutConfig(time_budget=0.5)
    a, ra = R.run_trial(actor, "banana_to_bowl", 5, rcfg, record=True)
    b, rb = R.run_trial(actor, "banana_to_bowl", 5, rcfg, record=True)
    np.testing.assert_array_equal(ra["actions"], rb["actions"])
    # drop_cues: the policy sees zeros in those fields, exactly as if the cues held zeros there
    rng = np.random.default_rng(3)
    obs = {"images": rng.integers(0, 255, (cfg.obs.frames, 16, 16, 3)).astype(np.uint8),
           "proprio": rng.standard_normal(7).astype(np.float32),
           "cues": {"heatmap": rng.random((16, 16)), "occupancy": rng.random((16, 16)),
                    "pca": rng.random((16, 16, 3)), "alpha": rng.random((16, 16)), "pose": rng.random(4)}}
    zeroed = {**obs, "cues": {**obs["cues"], "occupancy": np.zeros((16, 16)), "pca": np.zeros((16, 16, 3))}}
    scene = TS.build_task_scene("banana_to_bowl", 0)
    dropper = R.CheckpointActor(str(tmp_path), drop_cues=("occupancy", "pca"))
    out = []
    for act, o in ((dropper, obs), (actor, zeroed), (actor, obs)):
        act.seed = 0
        act.reset(scene)
        out.append(act.act(o))
    np.testing.assert_array_equal(out[0], out[1])
    assert np.abs(out[0] - out[2]).max() > 1e-4
    with pytest.raises(ValueError, match="drop_cues"):
        R.CheckpointActor(str(tmp_path), drop_cues=("depth",))
    assert a.chunks == 2 and a.method == "last5"
    c, rc = R.run_trial(actor, "banana_to_bowl", 6, rcfg, record=True)
    assert not np.array_equal(ra["actions"], rc["actions"])
    # the parameters act: zero parameters (eps = 0 exactly) give other actions for the same seed
    zero_dir = tmp_path / "zero"
    PC.save(zero_dir, 0, cfg, 2, jax.tree_util.tree_map(np.zeros_like, params), M.identity_stats(cfg), {"step": 0})
    _, rz = R.run_trial(R.CheckpointActor(str(zero_dir)), "banana_to_bowl", 5, rcfg, record=True)
    assert np.abs(ra["actions"] - rz["actions"]).max() > 1e-3


def test_segmentation_cues_match_the_recorded_demo_cues():
    ep = E.run_episode("cluttered_banana_to_bowl", 0, E.ScriptedExpertConfig(image_size=(12, 16), record_cues=True),
                       max_steps=3)
    scene = TS.build_task_scene("cluttered_banana_to_bowl", 0)
    import mujoco

    d = mujoco.MjData(scene.model)
    scene.reset(d)
    with SC.SegmentationCues(scene, 12, 16) as seg:
        tm, om, cm = seg.render(d, SC.current_pick(scene, [-1]))
    np.testing.assert_array_equal(tm, ep.cues["target_mask"][0])
    np.testing.assert_array_equal(om, ep.cues["object_mask"][0])
    np.testing.assert_array_equal(cm, ep.cues["class_map"][0])
    f = SC.cue_fields(tm, om, cm, ep.cues["target_pose"][0])
    np.testing.assert_array_equal(f["pca"][cm == 0], 0.0)
    np.testing.assert_array_equal(f["pca"][tm > 0], SC.CLASS_COLOURS[1 + SC.CUE_CLASSES.index("banana")][None]
                                  .repeat(int(tm.sum()), 0))


@pytest.mark.slow
def test_demo_cues_switch_to_the_next_pick_when_the_trials_do():
    """The recorded cue follows current_pick(first_placed), as the trials' cue does: r_t jumps
    from the placed toy to the banana at the step after the toy's first placement (released in
    the bowl), not later when the expert's next plan starts."""
    ep = E.run_episode("ordered_into_bowl", 0, E.ScriptedExpertConfig(image_size=(12, 16), record_cues=True),
                       max_steps=170)
    fp0 = ep.first_placed[0]
    assert 0 < fp0 < 140, ep.first_placed
    r = ep.cues["target_pose"][:, :3]
    jumps = np.linalg.norm(np.diff(r, axis=0), axis=1)
    assert int(np.argmax(jumps)) == fp0 and jumps[fp0] > 0.05, (fp0, int(np.argmax(jumps)), jumps.max())
    banana, toy = (1 + SC.CUE_CLASSES.index(c) for c in ("banana", "plush_toy"))
    for t in range(ep.length):
        cls = ep.cues["class_map"][t][ep.cues["target_mask"][t] > 0]
        assert np.all(cls == (toy if t <= fp0 else banana)), (t, fp0, np.unique(cls))


def test_current_pick_follows_the_instruction_order():
    scene = TS.build_task_scene("ordered_into_bowl", 0)
    picks = [k for k, o in enumerate(scene.objects) if o.role == "pick"]
    assert SC.current_pick(scene, [-1, -1, -1]) == picks[0]
    assert SC.current_pick(scene, [10, -1, -1]) == picks[1]
    assert SC.current_pick(scene, [10, 20, 30]) == picks[2]
    # as recorded at step t: a placement at step f counts from step f + 1 on
    assert [SC.current_pick_at(scene, [10, 20, -1], t) for t in (0, 10, 11, 20, 21, 99)] == \
        [picks[0], picks[0], picks[1], picks[1], picks[2], picks[2]]
    assert SC.current_pick_at(scene, [], 5) == picks[0]


def test_summary_rates_intervals_and_resume(tmp_path):
    calls = []

    class Fake:
        needs_cues = False

        def __init__(self, ok):
            self.ok = ok

    def fake_trial(actor, task, seed, cfg):
        calls.append((actor.label, seed))
        s = bool(actor.ok(seed))
        return R.TrialResult(task, seed, actor.label, s, 2.0 if s else float("nan"), seed % 3 == 0, "",
                             False, "", 10, 1.0, 2, 1.5, 0.1), None

    mp = pytest.MonkeyPatch()
    mp.setattr(R, "run_trial", fake_trial)
    try:
        path = str(tmp_path / "t.jsonl")
        actors = {"a": Fake(lambda s: s % 2 == 0), "b": Fake(lambda s: True)}
        trials = EV.evaluate_methods(actors, ["banana_to_bowl"], 6, seed0=0, jsonl=path, progress=False)
        assert len(calls) == 12 and len(trials) == 12
        calls.clear()
        again = EV.evaluate_methods(actors, ["banana_to_bowl"], 6, seed0=0, jsonl=path, progress=False)
        assert calls == [] and again == json.loads(json.dumps(trials))
    finally:
        mp.undo()
    rows = {r["method"]: r for r in EV.summarize(trials)}
    assert rows["a"]["success"]["k"] == 3 and rows["a"]["success"]["n"] == 6
    assert rows["b"]["success"]["rate"] == 1.0 and rows["b"]["success"]["hi"] == 1.0
    assert rows["a"]["collision_free"]["k"] == 4          # seeds 0 and 3 collide
    assert rows["a"]["success_time"] == 2.0
    lo, hi = rows["a"]["success"]["lo"], rows["a"]["success"]["hi"]
    assert 0.1 < lo < 0.5 < hi < 0.9
    table = EV.markdown(list(rows.values()))
    assert "| banana_to_bowl | a | 6 | 50 % [" in table
    # trials without the failure fields (recorded before they existed) count as not missed
    assert rows["a"]["missed_grasp"]["k"] == 0 and math.isnan(rows["a"]["close_offset_cm"])
    EV.plot(list(rows.values()), str(tmp_path / "p.png"))
    assert (tmp_path / "p.png").stat().st_size > 1000


def test_gripper_threshold_applies_the_command_as_binary():
    """A held command of 0.7 opens the fingers to ~0.7 of their travel, or fully when thresholded."""
    from jaxemg.sim.tasks import HOME_Q
    acts = np.tile(np.r_[HOME_Q, 0.7], (20, 1))
    out = {}
    for th in (False, True):
        _, rec = R.run_trial(R.ReplayActor(acts), "banana_to_bowl", 3,
                             R.RolloutConfig(time_budget=0.6, gripper_threshold=th), record=True)
        out[th] = float(rec["proprio"][-1, 6])
    assert abs(out[False] - 0.7) < 0.1 and out[True] > 0.95


def test_gripper_latch_holds_a_close_until_the_command_clearly_opens():
    cfg = R.RolloutConfig(gripper_latch=0.8)
    cmds = [1.0, 0.6, 0.45, 0.6, 0.75, 0.3, 0.85, 0.7, 0.2]
    out, g = [], 1.0
    for c in cmds:
        g = R.gripper_command(c, g, cfg)
        out.append(g)
    assert out == [1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0]
    assert R.gripper_command(0.7, 0.3, R.RolloutConfig()) == 0.7
    assert R.gripper_command(0.7, 0.3, R.RolloutConfig(gripper_threshold=True)) == 1.0
    with pytest.raises(ValueError, match="gripper_latch"):
        R.RolloutConfig(gripper_latch=0.4).validate()


def test_grasp_trace_lists_the_close():
    from jaxemg.trials.trace import grasp_trace
    ep = E.run_episode("banana_to_bowl", 3, NO_IMAGES)
    _, rec = R.run_trial(R.ReplayActor(ep.actions), "banana_to_bowl", 3, image_size=(12, 16), record=True)
    lines = grasp_trace(rec, ["banana", "bowl"], every=1)
    t0 = int(np.argmax(ep.actions[:, 6] < 0.9))
    assert lines[0] == f"close starts at step {t0}" and len(lines) == 1 + 16 + 60
    assert lines[1].split()[1] == str(t0 - 16) and "pads banana / banana" in lines[-1]
    rec_open = {**rec, "actions": np.ones_like(rec["actions"])}
    assert grasp_trace(rec_open) == []


def test_parallel_trials_equal_the_sequential_ones_in_order_and_resume(tmp_path):
    """jaxemg.trials.parallel: chunks of seeds through an executor (threads here; the studies'
    end-to-end tests use processes) give evaluate_methods' trials in its order, and resume."""
    calls = []

    def fake_trial(actor, task, seed, cfg):
        calls.append((actor.label, task, seed))
        s = (seed + len(task) + len(actor.label)) % 3 != 0
        return R.TrialResult(task, seed, actor.label, s, 2.0 if s else float("nan"), False, "", False, "", 10,
                             1.0, 2, 1.5, 0.1), None

    class Spec(TP.ActorSpec):
        def build(self):
            a = R.HoldActor()
            a.label = self.label
            return a

    mp = pytest.MonkeyPatch()
    mp.setattr(R, "run_trial", fake_trial)
    try:
        tasks = ["banana_to_bowl", "bottle_to_basket"]
        seq = EV.evaluate_methods({"a": R.HoldActor(), "bb": R.HoldActor()}, tasks, 5, seed0=7, progress=False)
        path = str(tmp_path / "t.jsonl")
        with cf.ThreadPoolExecutor(3) as ex:
            par = TP.evaluate_specs([Spec("a"), Spec("bb")], tasks, 5, 7, R.RolloutConfig(), ex, 3, path,
                                    progress=False)
            rt = lambda x: json.loads(json.dumps(x))           # noqa: E731  (one NaN object: comparable)
            assert rt(par) == rt(seq)
            calls.clear()
            again = TP.evaluate_specs([Spec("a"), Spec("bb")], tasks, 5, 7, R.RolloutConfig(), ex, 3, path,
                                      progress=False)
            assert calls == [] and rt(again) == rt(par)
            with pytest.raises(ValueError, match="labels must differ"):
                TP.evaluate_specs([Spec("a"), Spec("a")], tasks, 1, 0, R.RolloutConfig(), ex, 1)
    finally:
        mp.undo()
