"""Ground-truth scene cues of a task scene, from MuJoCo's segmentation render.

The simulation stand-in for the Gaussian-field cues of :mod:`jaxemg.grounding.cues` (H_t, O_t,
P_t, r_t), shared by the demo recorder (:mod:`jaxemg.sim.expert`, ``record_cues``), the
training samples (:mod:`jaxemg.policy.dataset`) and the closed-loop evaluation
(:mod:`jaxemg.trials.rollout`), so the policy sees the same fields in training and at test time.

Raw arrays (what demos store), per wrist-camera frame of (H, W) pixels:

  target_mask  (H, W) uint8  1 on pixels of the *current* pick object (the one being handled)
  object_mask  (H, W) uint8  1 on pixels of every other task object and of the container
  class_map    (H, W) uint8  1 + index into :data:`CUE_CLASSES` of the pixel's object, 0 = none
  target_pose  (4,) float32  r_t = [current pick object's centre in the base footprint frame
                             (m, :func:`jaxemg.robot.stance.world_to_footprint`), h = 0 (standing)]

Cue fields (:func:`cue_fields`, what the policy's injector reads, :class:`~jaxemg.grounding.cues.Cues`):
heatmap = target_mask, occupancy = object_mask, pca = :data:`CLASS_COLOURS` of class_map,
alpha = class_map > 0, pose = target_pose (all float32).

"Current" pick object (:func:`current_pick`): the first pick object, in the task's order, that
has not been placed yet (the last one once all are placed).
"""
from __future__ import annotations

import mujoco
import numpy as np

CUE_CLASSES = ("banana", "bottle", "plush_toy", "bowl", "basket")
"""Object classes of the ``class_map`` (value = 1 + index; other classes map to 0)."""

CLASS_COLOURS = np.asarray([[0.0, 0.0, 0.0],      # 0: no task object
                            [1.0, 0.85, 0.1],     # banana
                            [0.1, 0.6, 1.0],      # bottle
                            [1.0, 0.3, 0.6],      # plush_toy
                            [0.3, 0.9, 0.3],      # bowl
                            [0.6, 0.4, 0.2]],     # basket
                           np.float32)
"""(1 + len(CUE_CLASSES), 3) P_t stand-in colour of each ``class_map`` value."""
assert len(CLASS_COLOURS) == 1 + len(CUE_CLASSES)


def current_pick(scene, first_placed) -> int:
    """Index into ``scene.objects`` of the current pick object (module docstring);
    ``first_placed``: per pick object the step of its first placement, -1 = not yet
    (:attr:`jaxemg.sim.tasks.SuccessTracker.first_placed`)."""
    picks = [k for k, o in enumerate(scene.objects) if o.role == "pick"]
    for k, fp in zip(picks, first_placed):
        if fp < 0:
            return k
    return picks[-1]


def current_pick_at(scene, first_placed, t: int) -> int:
    """:func:`current_pick` as recorded at step ``t`` of an episode whose final
    ``first_placed`` steps are given: the placements of steps before ``t`` count (the cue of
    step t is recorded before that step's physics, :mod:`jaxemg.sim.expert`)."""
    return current_pick(scene, [f if 0 <= f < t else -1 for f in first_placed] or [-1])


def target_pose(scene, xyz: np.ndarray) -> np.ndarray:
    """(T, 4) float32 r_t of world centres ``xyz`` (T, 3): [footprint-frame position (m), 0]."""
    from jaxemg.robot.stance import world_to_footprint

    xyz = np.asarray(xyz, np.float32).reshape(-1, 3)
    p_b = np.asarray(world_to_footprint(xyz, np.asarray(scene.base_pos, np.float32)[None],
                                        np.asarray(scene.base_quat, np.float32)[None]), np.float32)
    return np.concatenate([p_b, np.zeros((len(xyz), 1), np.float32)], 1)


class SegmentationCues:
    """Renders the raw cue masks of a :class:`~jaxemg.sim.tasks.TaskScene` from its wrist camera.

    Args:
      scene: the task scene; height, width: image size in pixels (the policy's ``obs.image_size``).
    Call :meth:`render` per frame and :meth:`close` at the end (or use it as a context manager).
    """

    def __init__(self, scene, height: int, width: int):
        from jaxemg.sim.render import OffscreenRenderer

        m = scene.model
        self.scene = scene
        self.renderer = OffscreenRenderer(m, width, height)
        root = m.body_rootid
        # geom id -> task-object index (objects), len(objects) (container), -1 (anything else);
        # the extra last entry serves pixels that show no geom (gid -1)
        self.geom_owner = np.full(m.ngeom + 1, -1, np.int64)
        self.geom_class = np.zeros(m.ngeom + 1, np.uint8)
        owners = [(o.body_id, o.class_name) for o in scene.objects] + \
                 [(scene.container.body_id, scene.container.class_name)]
        for g in range(m.ngeom):
            for j, (b, cname) in enumerate(owners):
                if root[m.geom_bodyid[g]] == b or m.geom_bodyid[g] == b:
                    self.geom_owner[g] = j
                    self.geom_class[g] = 1 + CUE_CLASSES.index(cname) if cname in CUE_CLASSES else 0

    def render(self, data: mujoco.MjData, current: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(target_mask, object_mask, class_map), each (H, W) uint8, of the wrist camera now;
        ``current``: index into ``scene.objects`` of the current pick object."""
        ids = self.renderer.render(data, self.scene.wrist_camera, "segmentation")
        gid = np.where(ids[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), ids[..., 0], -1)
        owner = self.geom_owner[gid]
        return ((owner == current).astype(np.uint8), ((owner >= 0) & (owner != current)).astype(np.uint8),
                self.geom_class[gid])

    def close(self) -> None:
        self.renderer.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def cue_fields(target_mask, object_mask, class_map, pose) -> dict[str, np.ndarray]:
    """The float32 cue fields (module docstring) of raw arrays of any leading shape:
    masks (..., H, W), pose (..., 4) -> heatmap, occupancy, alpha (..., H, W), pca (..., H, W, 3),
    pose (..., 4)."""
    cm = np.asarray(class_map)
    return {"heatmap": np.asarray(target_mask, np.float32), "occupancy": np.asarray(object_mask, np.float32),
            "pca": CLASS_COLOURS[np.minimum(cm, len(CLASS_COLOURS) - 1)],
            "alpha": (cm > 0).astype(np.float32), "pose": np.asarray(pose, np.float32)}
