"""Success detectors of the manipulation tasks (:mod:`jaxemg.sim.tasks`).

Success (:class:`SuccessTracker`): a pick object is *placed* when its centre (body origin at
the centre of its bounds) is inside the container's inner footprint (a circle of radius
``inner_radius`` for the bowl, the inner rectangle of the basket, in the container frame),
below the container's rim height, and no finger pad touches it (released). A task succeeds
when every pick object is placed at the same time; the ordered task also needs their first
placements in the instruction order.
"""
from __future__ import annotations

import mujoco

from jaxemg.sim.tasks import TaskScene


def finger_contact(scene: TaskScene, data: mujoco.MjData, k: int) -> bool:
    """Whether a finger pad touches object ``k`` (index into ``scene.objects``)."""
    geoms = set(scene.objects[k].geom_ids)
    fingers = set(scene.finger_geoms)
    for i in range(data.ncon):
        c = data.contact[i]
        a, b = int(c.geom1), int(c.geom2)
        if (a in fingers and b in geoms) or (b in fingers and a in geoms):
            return True
    return False


def in_container(scene: TaskScene, data: mujoco.MjData, k: int) -> bool:
    """Whether the centre of object ``k`` is inside the container footprint, below the rim."""
    return scene.container.contains(scene.object_center(data, k))


def placed(scene: TaskScene, data: mujoco.MjData, k: int) -> bool:
    """Object ``k`` is in the container and released (no finger contact)."""
    return in_container(scene, data, k) and not finger_contact(scene, data, k)


class SuccessTracker:
    """Success detector of a task, updated once per control step.

    Attributes:
      first_placed: per pick object, the first step at which it was placed (-1 = not yet).
      success_step: first step at which the task succeeded (-1 = not yet).
    """

    def __init__(self, scene: TaskScene):
        self.scene = scene
        self.picks = [k for k, o in enumerate(scene.objects) if o.role == "pick"]
        self.first_placed = [-1] * len(self.picks)
        self.success_step = -1
        self._step = 0

    def status(self, data: mujoco.MjData) -> list[bool]:
        """Placed flags of the pick objects now."""
        return [placed(self.scene, data, k) for k in self.picks]

    def order_ok(self) -> bool:
        """Every pick placed at least once, first placements in the instruction order."""
        fp = self.first_placed
        if min(fp) < 0:
            return False
        return (not self.scene.task.ordered) or all(a < b for a, b in zip(fp[:-1], fp[1:]))

    def update(self, data: mujoco.MjData) -> bool:
        """Records step ``t`` (call once per control step); returns success now."""
        now = self.status(data)
        for i, p in enumerate(now):
            if p and self.first_placed[i] < 0:
                self.first_placed[i] = self._step
        ok = all(now) and self.order_ok()
        if ok and self.success_step < 0:
            self.success_step = self._step
        self._step += 1
        return ok

    @property
    def success(self) -> bool:
        return self.success_step >= 0


def task_success(scene: TaskScene, data: mujoco.MjData) -> bool:
    """Instantaneous success (ignores the order; use :class:`SuccessTracker` for ordered tasks)."""
    return all(placed(scene, data, k) for k, o in enumerate(scene.objects) if o.role == "pick")
