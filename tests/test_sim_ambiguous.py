"""The ambiguous banana-to-bowl task (issue 31 item 3): look-alikes beside and around the target,
a photo display of it, and grasping that photo counts as a false grasp."""
import math

import mujoco
import numpy as np
import pytest

from jaxemg.robot.arm_params import ARM
from jaxemg.sim import expert as E
from jaxemg.sim import mjspec_objects as MO
from jaxemg.sim import object_builders as OB
from jaxemg.sim import photo_display as PD
from jaxemg.sim import task_scene as TS
from jaxemg.sim import tasks as TK
from jaxemg.trials import rollout as R

TASK = "ambiguous_banana_to_bowl"


def _scene(seed):
    s = TS.build_task_scene(TASK, seed)
    d = mujoco.MjData(s.model)
    s.reset(d)
    return s, d


def test_layout_places_the_lookalikes_as_specified():
    spec = TK.TASKS[TASK]
    assert TASK not in TK.PAPER_TASKS and set(TK.PAPER_TASKS) < set(TK.TASKS)
    for seed in range(4):
        s, d = _scene(seed)
        banana, others = s.objects[0], s.objects[1:]
        assert [o.class_name for o in others] == list(spec.distractors)
        geom_rgba = lambda o: s.model.geom_rgba[list(o.geom_ids)]          # noqa: E731
        main = s.model.geom_rgba[banana.geom_ids[0]]
        for i, o in enumerate(others):
            tinted = np.allclose(geom_rgba(o), main[None], atol=1e-6)
            assert tinted == (i in spec.tinted), (seed, o.class_name)
        b_xy, b_yaw = d.xpos[banana.body_id][:2], banana.yaw
        grasp_xy = b_xy + np.array([[math.cos(b_yaw), -math.sin(b_yaw)], [math.sin(b_yaw), math.cos(b_yaw)]]) @ \
            banana.grasp[:2]
        for i in spec.near:                        # beside the banana's middle, not on the robot side
            o = others[i]
            xy = d.xpos[o.body_id][:2]
            assert np.linalg.norm(xy - grasp_xy) < o.radius + 0.04 + TK.TaskSceneConfig().near_gap
            assert xy[0] >= b_xy[0] - 0.05 - 1e-9
        photo = others[spec.distractors.index("photo")]
        assert spec.photo == "card" and s.model.geom_size[photo.geom_ids[0]][2] < 0.001   # face up
        assert s.objects.index(photo) not in [k for k, o in enumerate(s.objects) if o.role == "pick"]


def test_photo_card_pictures_the_target_as_seen_from_above():
    """The card's picture against MuJoCo's own ray casts straight down onto the target alone (a
    slow, obviously correct top-down photo): the same footprint and the same colours."""
    rng = np.random.default_rng(3)
    target = OB.banana(rng)
    h, w, extent, scale = 40, 120, (0.24, 0.08), 0.9
    pic = PD.top_down_picture(target, (h, w), extent, (0.5, 0.4, 0.3), scale)
    spec = mujoco.MjSpec()
    MO.add_object(spec, spec.worldbody.add_body(), target, "t")
    m = spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    lo, hi = target.bounds()
    c = 0.5 * (lo + hi)
    geomid = np.zeros(1, np.int32)
    hit = np.zeros((h, w), bool)
    colour = np.zeros((h, w, 3))
    for i in range(h):
        for j in range(w):
            x = c[0] + ((j + 0.5) / w - 0.5) * extent[0] / scale
            y = c[1] + (0.5 - (i + 0.5) / h) * extent[1] / scale
            dist = mujoco.mj_ray(m, d, np.array([x, y, 1.0]), np.array([0, 0, -1.0]), None, 1, -1, geomid)
            if dist >= 0:
                hit[i, j], colour[i, j] = True, m.geom_rgba[geomid[0], :3]
    mask = np.any(np.abs(pic.astype(float) / 255 - [0.5, 0.4, 0.3]) > 0.02, axis=-1)
    iou = (mask & hit).sum() / (mask | hit).sum()
    assert hit.sum() > 200 and iou > 0.9, iou
    both = mask & hit           # each pixel: the hit part's colour times one shade (0.65-1.0)
    shade = pic[both].astype(float) / 255 / colour[both]
    assert np.all(shade.std(-1) < 0.03) and np.median(shade.mean(-1)) > 0.6 and np.all(shade < 1.01)


@pytest.mark.slow
def test_expert_still_solves_the_task():
    ok = [E.run_episode(TASK, seed, E.ScriptedExpertConfig(image_size=(0, 0))).success for seed in range(3)]
    assert all(ok), ok


def test_grasping_the_photo_is_a_false_grasp():
    """The expert's pick-and-place plan aimed at the photo display instead of the banana lifts it,
    and the trial monitor (current pick: the banana) names it as the false grasp."""
    s, d = _scene(0)
    k = next(i for i, o in enumerate(s.objects) if o.class_name == "photo")
    ex = E.ScriptedExpert(s, E.ScriptedExpertConfig(image_size=(0, 0), hover=0.03, noise=0.0), 0)
    mon = R.TrialMonitor(s, d, R.RolloutConfig())
    q, g = d.qpos[s.arm_qpos].copy(), 1.0
    for qw, gw, label in ex.plan_pick_place(d, k, s.container.pos[:2], q)[:4]:    # pre-grasp .. lift
        for qt, gt in ex.segment(q, g, qw, gw):
            d.ctrl[s.arm_ctrl] = qt
            d.ctrl[s.finger_ctrl] = gt * ARM.finger_range[1]
            mujoco.mj_step(s.model, d, nstep=s.config.substeps)
            mon.update(d, 0, gt)
        q, g = qw, gw
    assert mon.false_grasp_object == s.objects[k].body
    assert s.object_center(d, k)[2] > mon.start[k, 2] + 0.05
    assert 0 not in mon.lifted
