"""Manipulation tasks, success detectors, the scripted expert and the demo files
(jaxemg.sim.tasks / expert / demos)."""
import concurrent.futures as cf
import dataclasses
import json

import mujoco
import numpy as np
import pytest

from jaxemg.parallel import cpu_pool
from jaxemg.sim import demos as D
from jaxemg.sim import expert as E
from jaxemg.sim import tasks as TK
from jaxemg.sim import success as SU
from jaxemg.sim import task_scene as TS
from jaxemg.robot import arm_kinematics as ak

SMALL = E.ScriptedExpertConfig(image_size=(24, 32))


def _put(scene, data, k, center_xyz, yaw=0.0):
    """Moves free object k so that the centre of its bounds is at ``center_xyz`` (upright)."""
    o = scene.objects[k]
    R = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    a = o.qpos_adr
    data.qpos[a:a + 3] = np.asarray(center_xyz) - R @ o.center_offset
    data.qpos[a + 3:a + 7] = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
    mujoco.mj_forward(scene.model, data)


def _scene(task, seed=0):
    s = TS.build_task_scene(task, seed)
    d = mujoco.MjData(s.model)
    s.reset(d)
    return s, d


def test_unknown_task_names_the_known_ones():
    with pytest.raises(ValueError, match="banana_to_bowl"):
        TK.get_task("banana_to_basket")
    with pytest.raises(ValueError, match="unknown task"):
        TS.build_task_scene("nope", 0)
    assert TK.task_names(" banana_to_bowl,, bottle_to_basket ") == ["banana_to_bowl", "bottle_to_basket"]
    with pytest.raises(ValueError, match="'bananas'"):
        TK.task_names("banana_to_bowl,bananas")


@pytest.mark.parametrize("task", list(TK.TASKS))
def test_scene_layout(task):
    s, d = _scene(task, 3)
    spec = TK.TASKS[task]
    assert [o.class_name for o in s.picks] == list(spec.picks)
    assert len(s.objects) == len(spec.picks) + len(spec.distractors)
    assert s.model.opt.timestep == pytest.approx(1 / 480)
    assert s.model.nq == 20 + 7 * len(s.objects)   # no free base joint
    assert s.arm_qpos == slice(12, 18) and s.finger_qpos == slice(18, 20) and s.leg_qpos == slice(0, 12)
    np.testing.assert_allclose(d.qpos[s.arm_qpos], TK.HOME_Q)
    np.testing.assert_allclose(d.site("tcp").xpos, [0.28, 0.0, 0.56], atol=0.01)   # HOME_Q's docstring
    for k in range(len(s.objects)):          # every object starts on the table, outside the container
        assert not SU.placed(s, d, k)
        assert abs(d.xpos[s.objects[k].body_id][2] - s.table_top) < 1e-9
    # same seed, same scene; another seed, another layout
    s2 = TS.build_task_scene(task, 3)
    np.testing.assert_array_equal(s2.init_qpos, s.init_qpos)
    assert not np.array_equal(TS.build_task_scene(task, 4).init_qpos, s.init_qpos)


def test_bowl_detector_inside_outside_rim():
    s, d = _scene("banana_to_bowl")
    c = s.container
    assert not SU.placed(s, d, 0)                                  # on the table
    _put(s, d, 0, c.pos + [0, 0, 0.02])
    assert SU.in_container(s, d, 0) and SU.placed(s, d, 0) and SU.task_success(s, d)
    _put(s, d, 0, c.pos + [c.inner_half[0] + 0.01, 0, 0.02])       # beyond the inner footprint
    assert not SU.in_container(s, d, 0)
    _put(s, d, 0, np.r_[c.pos[:2], c.rim_z + 0.02])                # above the rim (carried over it)
    assert not SU.in_container(s, d, 0)


def test_basket_detector_rectangle():
    s, d = _scene("bottle_to_basket")
    c = s.container
    ex, ey = np.cos(c.yaw), np.sin(c.yaw)
    _put(s, d, 0, c.pos + [0, 0, 0.05])
    assert SU.placed(s, d, 0)
    # inside along the long side, outside along the short side at the same distance
    r = 0.5 * (c.inner_half[0] + c.inner_half[1])
    _put(s, d, 0, c.pos + [r * ex, r * ey, 0.05])
    assert SU.in_container(s, d, 0)
    _put(s, d, 0, c.pos + [-r * ey, r * ex, 0.05])
    assert not SU.in_container(s, d, 0)


@pytest.mark.slow
def test_still_grasped_is_not_success():
    s, d = _scene("banana_to_bowl")
    c = s.container
    tcp = c.pos + [0, 0, 0.03]
    R = E.top_down_rotation(0.0)
    ik = ak.solve_ik_multi_seed(tcp.astype(np.float32), ak.ik_seeds(), s.base_pos.astype(np.float32), None,
                                R.astype(np.float32))
    assert bool(ik.feasible)
    d.qpos[s.arm_qpos] = np.asarray(ik.q)
    d.qpos[s.finger_qpos] = 0.0            # closed: both pads inside the banana
    _put(s, d, 0, tcp, yaw=0.0)            # banana axis along x, across the pads' closing axis (y)
    assert SU.in_container(s, d, 0)
    assert SU.finger_contact(s, d, 0)
    assert not SU.placed(s, d, 0) and not SU.task_success(s, d)
    d.qpos[s.arm_qpos] = TK.HOME_Q          # hand away: released
    mujoco.mj_forward(s.model, d)
    assert SU.placed(s, d, 0)


def test_ordered_tracker_needs_the_instruction_order():
    s, d = _scene("ordered_into_bowl")
    pts = s.container.place_points(3)
    z = s.container.floor_z + 0.03
    home = [s.object_center(d, k) for k in range(3)]

    def run(order):
        for k in range(3):
            _put(s, d, k, home[k])
        tr = SU.SuccessTracker(s)
        tr.update(d)
        for k in order:                      # one placement per step
            _put(s, d, k, np.r_[pts[k], z])
            tr.update(d)
        return tr

    good = run([0, 1, 2])
    assert good.success and good.first_placed == [1, 2, 3] and good.success_step == 3
    bad = run([2, 0, 1])
    assert SU.task_success(s, d)             # all three are in the bowl ...
    assert not bad.success and not bad.order_ok()   # ... but the bottle went first


@pytest.mark.slow
def test_expert_episode_succeeds_and_is_reproducible(tmp_path):
    ep = E.run_episode("banana_to_bowl", 0, SMALL)
    assert ep.success, ep.first_placed
    T = ep.length
    assert 60 < T < 400 and ep.fps == 30
    assert ep.images.shape == (T, 24, 32, 3) and ep.images.dtype == np.uint8
    assert ep.images.std() > 5               # not a blank frame
    for name, shape in (("qpos", (T, 6)), ("qvel", (T, 6)), ("gripper", (T, 1)), ("proprio", (T, 7)),
                        ("actions", (T, 7))):
        a = getattr(ep, name)
        assert a.shape == shape and a.dtype == np.float32, name
    np.testing.assert_array_equal(ep.proprio[:, :6], ep.qpos)
    lo, hi = (np.asarray(x) for x in ak.joint_limits())
    assert np.all(ep.actions[:, :6] >= lo - 1e-6) and np.all(ep.actions[:, :6] <= hi + 1e-6)
    g = ep.actions[:, 6]
    assert g.min() == 0.0 and g.max() == 1.0 and np.all((g >= 0) & (g <= 1))
    # 30 Hz joint targets are smooth: no step larger than joint_speed / fps (plus slack)
    assert np.abs(np.diff(ep.actions[:, :6], axis=0)).max() < 2.0 * SMALL.joint_speed / 30
    # the gripper is closed (command 0) while carrying and open at the end
    assert ep.gripper[-1, 0] > 0.9 and ep.gripper[:, 0].min() < 0.5

    again = E.run_episode("banana_to_bowl", 0, SMALL)
    for name in D.ARRAYS:
        np.testing.assert_array_equal(getattr(again, name), getattr(ep, name), err_msg=name)

    path = D.save_episode(tmp_path / "ep.npz", ep)
    back = D.load_episode(path)
    for name in D.ARRAYS:
        np.testing.assert_array_equal(back[name], getattr(ep, name), err_msg=name)
    assert back["meta"]["task"] == "banana_to_bowl" and back["meta"]["fps"] == 30
    assert back["meta"]["image_size"] == [24, 32] and back["meta"]["success"] is True
    assert back["instruction_embedding"].shape == (512,)
    np.testing.assert_allclose(np.linalg.norm(back["instruction_embedding"]), 1.0, rtol=1e-5)


def test_generate_keeps_successes_and_writes_summary(tmp_path):
    cfg = E.ScriptedExpertConfig(image_size=(0, 0))          # physics only: fast
    s = D.generate("bottle_to_basket", 2, tmp_path, seed0=0, cfg=cfg, progress=False)
    assert s["kept"] == 2 and s["tried"] >= 2 and 0 < s["success_rate"] <= 1
    files = sorted((tmp_path / "bottle_to_basket").glob("*.npz"))
    assert len(files) == 2
    for f in files:
        assert D.load_episode(f)["meta"]["success"] is True
    summary = D.main(["--tasks", "banana_to_bowl", "--num", "1", "--out", str(tmp_path / "cli"),
                      "--height", "0"])
    written = json.loads((tmp_path / "cli" / "summary.json").read_text())
    assert written["tasks"]["banana_to_bowl"]["kept"] == 1 == summary["tasks"]["banana_to_bowl"]["kept"]
    with pytest.raises(ValueError, match="unknown task"):
        D.main(["--tasks", "banana,bowl", "--num", "1", "--out", str(tmp_path / "bad")])


def test_generate_continues_a_directory_like_a_fresh_larger_run(tmp_path):
    cfg = E.ScriptedExpertConfig(image_size=(0, 0))
    D.generate("banana_to_bowl", 2, tmp_path / "grown", seed0=5, cfg=cfg, progress=False)
    first = {f.name: f.read_bytes() for f in (tmp_path / "grown" / "banana_to_bowl").glob("*.npz")}
    grown = D.generate("banana_to_bowl", 3, tmp_path / "grown", seed0=5, cfg=cfg, progress=False)
    fresh = D.generate("banana_to_bowl", 3, tmp_path / "fresh", seed0=5, cfg=cfg, progress=False)
    assert grown["kept_seeds"] == fresh["kept_seeds"] and grown["failed_seeds"] == fresh["failed_seeds"]
    assert grown["mean_length_steps"] == fresh["mean_length_steps"]
    files = sorted(f.name for f in (tmp_path / "grown" / "banana_to_bowl").glob("*.npz"))
    assert files == sorted(f.name for f in (tmp_path / "fresh" / "banana_to_bowl").glob("*.npz"))
    for name, data in first.items():             # the existing episodes were not rewritten
        assert (tmp_path / "grown" / "banana_to_bowl" / name).read_bytes() == data
    a = D.load_episode(tmp_path / "grown" / "banana_to_bowl" / files[-1])
    b = D.load_episode(tmp_path / "fresh" / "banana_to_bowl" / files[-1])
    np.testing.assert_array_equal(a["actions"], b["actions"])
    # a directory made with other settings is refused, not mixed
    with pytest.raises(ValueError, match="image size"):
        D.generate("banana_to_bowl", 4, tmp_path / "grown", seed0=5, cfg=E.ScriptedExpertConfig(image_size=(8, 8)),
                   progress=False)
    with pytest.raises(ValueError, match="--seed 9"):
        D.generate("banana_to_bowl", 4, tmp_path / "grown", seed0=9, cfg=cfg, progress=False)
    assert len(list((tmp_path / "grown" / "banana_to_bowl").glob("*.npz"))) == 3


def test_the_layout_cap_changes_no_scene_that_fits_below_it():
    """Ordered seed 504 finds no layout in 50 draws (a trial crashed on it); the default cap finds
    one, and raising the cap leaves a scene that fits in fewer draws as it was."""
    small = dataclasses.replace(TK.TaskSceneConfig(), max_layouts=50)
    with pytest.raises(RuntimeError, match="no layout in 50 tries"):
        TS.build_task_scene("ordered_into_bowl", 504, small)
    assert TS.build_task_scene("ordered_into_bowl", 504).objects
    a, b = TS.build_task_scene("ordered_into_bowl", 503, small), TS.build_task_scene("ordered_into_bowl", 503)
    np.testing.assert_array_equal(a.model.body_pos, b.model.body_pos)
    np.testing.assert_array_equal(a.model.geom_size, b.model.geom_size)
    np.testing.assert_array_equal(a.model.geom_rgba, b.model.geom_rgba)


def _same_runs(a_dir, b_dir, a, b):
    assert a["kept_seeds"] == b["kept_seeds"] and a["failed_seeds"] == b["failed_seeds"] and a["tried"] == b["tried"]
    names = sorted(f.name for f in a_dir.glob("*.npz"))
    assert names == sorted(f.name for f in b_dir.glob("*.npz")) and len(names) == a["kept"]
    for n in names:
        x, y = D.load_episode(a_dir / n), D.load_episode(b_dir / n)
        for k in D.ARRAYS:
            np.testing.assert_array_equal(x[k], y[k], err_msg=f"{n} {k}")


@pytest.mark.slow
def test_generate_with_an_executor_keeps_the_same_seeds_files_and_order(tmp_path):
    """Batches of seeds through an executor (threads here; processes below) give the run made
    one seed at a time, failures included (seed 3 of bottle-to-basket fails at 0.03 rad)."""
    cfg = E.ScriptedExpertConfig(image_size=(0, 0), action_noise=0.03)
    one = D.generate("bottle_to_basket", 4, tmp_path / "one", seed0=0, cfg=cfg, progress=False)
    eps = []
    with cf.ThreadPoolExecutor(2) as ex:
        par = D.generate("bottle_to_basket", 4, tmp_path / "par", seed0=0, cfg=cfg, progress=False,
                         executor=ex, batch=4, episodes_out=eps)
    _same_runs(tmp_path / "one" / "bottle_to_basket", tmp_path / "par" / "bottle_to_basket", one, par)
    assert [e.seed for e in eps] == one["kept_seeds"] and all(e.success for e in eps)
    assert one["failed_seeds"], "no failure among the seeds tried: the test no longer covers one"
    with cf.ThreadPoolExecutor(2) as ex:          # an executor run continues a directory, too
        grown = D.generate("bottle_to_basket", 5, tmp_path / "par", seed0=0, cfg=cfg, progress=False,
                           executor=ex, batch=3)
    fresh = D.generate("bottle_to_basket", 5, tmp_path / "fresh", seed0=0, cfg=cfg, progress=False)
    _same_runs(tmp_path / "par" / "bottle_to_basket", tmp_path / "fresh" / "bottle_to_basket", grown, fresh)


@pytest.mark.slow
def test_generate_in_spawned_cpu_processes_matches_one_process(tmp_path):
    """``python -m jaxemg.sim.demos --workers 2`` writes the files of a one-process run."""
    cfg = E.ScriptedExpertConfig(image_size=(0, 0))
    one = D.generate("banana_to_bowl", 2, tmp_path / "one", seed0=3, cfg=cfg, progress=False)
    summary = D.main(["--tasks", "banana_to_bowl", "--num", "2", "--seed", "3", "--out", str(tmp_path / "par"),
                      "--height", "0", "--workers", "2"])
    par = summary["tasks"]["banana_to_bowl"]
    _same_runs(tmp_path / "one" / "banana_to_bowl", tmp_path / "par" / "banana_to_bowl", one, par)
    with pytest.raises(ValueError, match="workers must be >= 1"):
        cpu_pool(0)


@pytest.mark.parametrize("task", list(TK.TASKS))
@pytest.mark.slow
def test_expert_solves_every_task_physics_only(task):
    ep = E.run_episode(task, 1, E.ScriptedExpertConfig(image_size=(0, 0)))
    assert ep.success, ep.first_placed
    assert ep.images.shape == (ep.length, 0, 0, 3)
    fp = ep.first_placed
    assert len(fp) == len(TK.TASKS[task].picks) and min(fp) > 0
    if TK.TASKS[task].ordered:
        assert list(fp) == sorted(fp)


def test_episodes_record_the_privileged_object_poses(tmp_path):
    """object_poses (T, K, 7): every task object's world pose then the container's, before each
    step's action; step 0 is the reset state, the picked object moves, the static container does
    not; saved and loaded with the demo."""
    ep = E.run_episode("bottle_to_basket", 2, E.ScriptedExpertConfig(image_size=(0, 0)), max_steps=120)
    s = TS.build_task_scene("bottle_to_basket", 2)
    d = mujoco.MjData(s.model)
    s.reset(d)
    T, K = ep.actions.shape[0], len(s.objects) + 1
    assert ep.object_poses.shape == (T, K, 7) and ep.object_poses.dtype == np.float32
    for k, o in enumerate(s.objects):
        np.testing.assert_allclose(ep.object_poses[0, k], d.qpos[o.qpos_adr:o.qpos_adr + 7], atol=1e-6)
    np.testing.assert_allclose(ep.object_poses[:, -1], np.broadcast_to(ep.object_poses[0, -1], (T, 7)))
    np.testing.assert_allclose(ep.object_poses[:, -1, :3], np.broadcast_to(s.container.pos, (T, 3)), atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(ep.object_poses[..., 3:], axis=-1), 1.0, atol=1e-5)
    pick = next(k for k, o in enumerate(s.objects) if o.role == "pick")
    assert np.ptp(ep.object_poses[:, pick, 2]) > 0.02      # lifted within 120 steps (4 s)
    loaded = D.load_episode(D.save_episode(tmp_path / "ep000_seed2.npz", ep))
    np.testing.assert_array_equal(loaded["object_poses"], ep.object_poses)


def test_episodes_record_the_pad_midpoint_and_the_grasp_closes_on_the_object(tmp_path):
    """pad_pos (T, 3): the finger pads' midpoint before each step; at the reset it is the pads'
    mean position in a fresh forward pass, and when the expert's close command crosses 0.5 the
    pads are within 5 cm of the pick object's body origin (its lowest point; 25 cm away at the
    reset); saved and loaded with the demo."""
    ep = E.run_episode("banana_to_bowl", 4, E.ScriptedExpertConfig(image_size=(0, 0)), max_steps=80)
    s = TS.build_task_scene("banana_to_bowl", 4)
    d = mujoco.MjData(s.model)
    s.reset(d)
    mujoco.mj_forward(s.model, d)
    assert ep.pad_pos.shape == (ep.length, 3) and ep.pad_pos.dtype == np.float32
    np.testing.assert_allclose(ep.pad_pos[0], np.mean(d.geom_xpos[list(s.finger_geoms)], 0), atol=1e-5)
    t = int(np.argmax(ep.actions[:, 6] < 0.5))
    assert t > 0
    pick = next(k for k, o in enumerate(s.objects) if o.role == "pick")
    assert np.linalg.norm(ep.pad_pos[t] - ep.object_poses[t, pick, :3]) < 0.05
    loaded = D.load_episode(D.save_episode(tmp_path / "ep000_seed4.npz", ep))
    np.testing.assert_array_equal(loaded["pad_pos"], ep.pad_pos)


def test_expert_options_noise_records_the_plan_ramp_off_is_binary_settle_holds():
    """action_noise perturbs what is executed, not what is recorded (the first pick's plan is made
    before anything moves, so its actions equal the noise-free episode's while the joints do
    not); gripper_ramp=False gives a 0/1 command; gripper_settle holds the grasp pose first."""
    base = E.ScriptedExpertConfig(image_size=(0, 0))
    clean = E.run_episode("banana_to_bowl", 5, base, max_steps=60)
    noisy = E.run_episode("banana_to_bowl", 5, dataclasses.replace(base, action_noise=0.03), max_steps=60)
    np.testing.assert_array_equal(noisy.actions, clean.actions)
    dq = np.abs(noisy.qpos - clean.qpos).max()
    assert 0.003 < dq < 0.2
    binary = E.run_episode("banana_to_bowl", 5, dataclasses.replace(base, gripper_ramp=False), max_steps=90)
    assert set(np.unique(binary.actions[:, 6])) == {0.0, 1.0}
    settle = E.run_episode("banana_to_bowl", 5, dataclasses.replace(base, gripper_settle=0.2), max_steps=90)
    t_clean, t_settle = (int(np.argmax(e.actions[:, 6] < 1.0)) for e in (clean, settle))
    assert t_settle == t_clean + 6                                     # 0.2 s at 30 Hz
    np.testing.assert_array_equal(settle.actions[t_clean - 1:t_settle, :6],
                                  np.broadcast_to(clean.actions[t_clean - 1, :6], (7, 6)))


def test_expert_quiet_phases_fade_the_noise_before_the_close():
    """action_noise_quiet=("grasp", "close"): the noise stream is the same (the pre-grasp joints
    equal the plain DART episode's), but by the time the gripper starts closing the pads are back
    on the noise-free plan (plain DART 0.03 leaves them ~1.7 cm off here)."""
    base = E.ScriptedExpertConfig(image_size=(0, 0))
    clean = E.run_episode("banana_to_bowl", 5, base, max_steps=45)
    plain = E.run_episode("banana_to_bowl", 5, dataclasses.replace(base, action_noise=0.03), max_steps=45)
    quiet = E.run_episode("banana_to_bowl", 5, dataclasses.replace(
        base, action_noise=0.03, action_noise_quiet=("grasp", "close")), max_steps=45)
    np.testing.assert_array_equal(quiet.actions, plain.actions)
    np.testing.assert_array_equal(quiet.qpos[:12], plain.qpos[:12])          # pre-grasp: gain 1
    t = int(np.argmax(clean.actions[:, 6] < 1.0))                             # the close starts
    off_plain, off_quiet = (float(np.linalg.norm(e.pad_pos[t] - clean.pad_pos[t])) for e in (plain, quiet))
    assert off_plain > 0.008 and off_quiet < 0.25 * off_plain, (off_plain, off_quiet)
