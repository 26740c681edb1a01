"""The collision and false-grasp monitor of a closed-loop trial (the rules: the docstring of
:mod:`jaxemg.trials.rollout`, "Monitors")."""
from __future__ import annotations

import math

import mujoco
import numpy as np

from jaxemg.sim import tasks as TK

ARM_BODIES = ("arm_yaw", "arm_shoulder", "arm_elbow", "arm_forearm_roll", "arm_wrist_pitch",
              "arm_wrist_roll", "finger_left", "finger_right")
"""Bodies whose geoms are checked for collisions (the arm from the yaw link to the fingers)."""


class TrialMonitor:
    """Collision and false-grasp detector of one trial (module docstring)."""

    def __init__(self, scene: TK.TaskScene, data: mujoco.MjData, cfg):
        """``cfg``: the trial's :class:`jaxemg.trials.rollout.RolloutConfig` (penetration,
        knock_distance, lift_height)."""
        m = scene.model
        self.scene, self.cfg, self.m = scene, cfg, m
        arm_bodies = {mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in ARM_BODIES}
        pads = set(scene.finger_geoms)
        self.links = np.asarray([g for g in range(m.ngeom) if m.geom_bodyid[g] in arm_bodies and g not in pads])
        table = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "table_top")
        cont = [g for g in range(m.ngeom) if m.geom_bodyid[g] == scene.container.body_id
                and (m.geom_contype[g] or m.geom_conaffinity[g])]
        self.obstacles, self.names = [table] + cont, ["table"] + ["container"] * len(cont)
        self.owner = {}                                   # object geom -> object index
        for k, o in enumerate(scene.objects):
            for g in o.geom_ids:
                self.owner[g] = k
                self.obstacles.append(g)
                self.names.append(o.body)
        self.obstacles = np.asarray(self.obstacles)
        self.container_geoms = set(cont)
        self.pads = tuple(scene.finger_geoms)
        self.start = np.stack([scene.object_center(data, k) for k in range(len(scene.objects))])
        self.collision_with = ""
        self.false_grasp_object = ""
        self.lifted: set[int] = set()
        self.close_offset = float("nan")
        self._open = True
        self._fromto = np.zeros(6)

    def _first(self, attr: str, value: str) -> None:
        if not getattr(self, attr):
            setattr(self, attr, value)

    def touching(self, data: mujoco.MjData) -> tuple[dict[int, set[int]], bool]:
        """({pad geom: indices into scene.objects it touches}, whether a pad touches the container)."""
        touching, container = {p: set() for p in self.pads}, False
        for c in range(data.ncon):
            con = data.contact[c]
            a, b = int(con.geom1), int(con.geom2)
            for p, other in ((a, b), (b, a)):
                if p not in touching:
                    continue
                container = container or other in self.container_geoms
                k = self.owner.get(other)
                if k is not None:
                    touching[p].add(k)
        return touching, container

    def pad_touch(self, data: mujoco.MjData) -> np.ndarray:
        """(2,) int32 per finger pad (left, right): the lowest index into scene.objects it touches,
        -1 none (the container and the table do not count)."""
        t, _ = self.touching(data)
        return np.asarray([min(t[p]) if t[p] else -1 for p in self.pads], np.int32)

    def update(self, data: mujoco.MjData, current: int, gripper: float = 1.0) -> None:
        """Checks the state after a control step; ``current``: the current pick object's index;
        ``gripper``: the step's gripper command in [0, 1] (1 = open)."""
        m, cfg, scene = self.m, self.cfg, self.scene
        if self._open and gripper < 0.5 and math.isnan(self.close_offset):
            mid = np.mean(data.geom_xpos[list(self.pads)], axis=0)
            self.close_offset = float(np.linalg.norm(mid - scene.object_center(data, current)))
        self._open = gripper >= 0.5
        # arm links vs obstacles: bounding-sphere prefilter, then the exact signed distance
        pa, ra = data.geom_xpos[self.links], m.geom_rbound[self.links]
        pb, rb = data.geom_xpos[self.obstacles], m.geom_rbound[self.obstacles]
        gap = np.linalg.norm(pa[:, None] - pb[None], axis=-1) - ra[:, None] - rb[None]
        for i, j in zip(*np.nonzero(gap < 0)):
            if self.owner.get(int(self.obstacles[j])) == current:
                continue          # the wrist closes around the object it grasps
            dist = mujoco.mj_geomDistance(m, data, int(self.links[i]), int(self.obstacles[j]), 0.01, self._fromto)
            if dist < -cfg.penetration:
                self._first("collision_with", f"{m.body(m.geom_bodyid[self.links[i]]).name}->{self.names[j]}")
        # finger pads: contacts with the container or a non-current object; both pads on one object
        touching, container = self.touching(data)
        if container:
            self._first("collision_with", "finger_pad->container")
        for k in sorted(set.union(*touching.values()) - {current}):
            self._first("collision_with", f"finger_pad->{scene.objects[k].body}")
        held = set.intersection(*touching.values()) if touching else set()
        for k in held:
            if scene.object_center(data, k)[2] > self.start[k, 2] + cfg.lift_height:
                if k == current:
                    self.lifted.add(k)
                else:
                    self._first("false_grasp_object", scene.objects[k].body)
        for k, o in enumerate(scene.objects):
            if o.role == "distractor":
                moved = float(np.hypot(*(scene.object_center(data, k)[:2] - self.start[k, :2])))
                if moved > cfg.knock_distance:
                    self._first("collision_with", f"knocked {o.body}")


# ----------------------------------------------------------------------------- actors
