"""Task scenes as scenes of the grounding machinery (:mod:`jaxemg.sim.render`).

:class:`TaskViewScene` exposes what :class:`jaxemg.sim.render.ViewRenderer` reads from a scene
(``model``, ``view_camera``, ``geom_instance``, ``class_ids``, ``class_names``,
``config.shadows``) for a :class:`jaxemg.sim.tasks.TaskScene`:

* instances: ``scene.objects[k]`` (pick objects, then distractors) is instance ``k + 1``, the
  container is instance ``len(objects) + 1``; floor, table and robot are structure (0). Class
  ids index :data:`jaxemg.sim.object_classes.CLASS_NAMES` (every task class is in it).
* ``model`` is a render-only copy of the task model (the renderer moves its camera
  :data:`~jaxemg.sim.tasks.VIEW_CAMERA`; the physics model is never edited). By default
  the robot's geoms and every site are moved to the hidden group :data:`HIDDEN_GROUP` in it
  (not drawn in RGB, depth or segmentation; alpha 0 would still write depth): the grounding views see
  the static scene only, as a real pipeline masks its own gripper out of the wrist images
  (the arm moves between views, a static field cannot hold it).

:class:`TaskViewRenderer` is a ViewRenderer of such a scene that renders the task's *current*
state: :meth:`TaskViewRenderer.sync` copies ``qpos`` of the trial's ``MjData`` (objects move
during a trial) and runs ``mj_kinematics``. Frames: world z up; cameras OpenCV ``T_cw``.
"""
from __future__ import annotations

import copy
import dataclasses

import mujoco
import numpy as np

from jaxemg.sim import tasks as TK
from jaxemg.sim.object_classes import CLASS_NAMES, class_index
from jaxemg.sim.render import ViewRenderer

HIDDEN_GROUP = 5
"""Geom group of the robot's geoms in the render copy: MuJoCo's default visual options
(``mjvOption.geomgroup``, what ``mujoco.Renderer.update_scene`` uses) draw groups 0-2 only."""


@dataclasses.dataclass(frozen=True)
class TaskViewConfig:
    """Render settings of the grounding views."""

    shadows: bool = False
    """Shadows in the RGB views (the wrist images of the trials have none by default)."""
    show_robot: bool = False
    """Keep the robot's geoms visible (module docstring)."""


class TaskViewScene:
    """A TaskScene as a :mod:`jaxemg.sim.render` scene (module docstring).

    Attributes:
      task_scene: the TaskScene; model: render-only MjModel copy; view_camera: id of its
      movable camera; geom_instance: (ngeom,) int32 instance id per geom; class_ids:
      (num_instances,) int32 class index per instance id; class_names: CLASS_NAMES;
      config: the TaskViewConfig (``shadows``).
    """

    def __init__(self, scene: TK.TaskScene, config: TaskViewConfig = TaskViewConfig()):
        m0 = scene.model
        self.task_scene, self.config = scene, config
        self.model = copy.deepcopy(m0)
        self.view_camera = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, TK.VIEW_CAMERA)
        if self.view_camera < 0:
            raise ValueError(f"task scene model has no camera {TK.VIEW_CAMERA!r} (built by an older build_task_scene?)")
        root = m0.body_rootid[m0.geom_bodyid]                     # (ngeom,) root body per geom
        owners = [o.body_id for o in scene.objects] + [scene.container.body_id]
        self.geom_instance = np.zeros(m0.ngeom, np.int32)
        for k, b in enumerate(owners, start=1):
            self.geom_instance[(root == b) | (m0.geom_bodyid == b)] = k
        names = [o.class_name for o in scene.objects] + [scene.container.class_name]
        self.class_ids = np.asarray([0] + [class_index(n) for n in names], np.int32)
        self.class_names = CLASS_NAMES
        base = mujoco.mj_name2id(m0, mujoco.mjtObj.mjOBJ_BODY, "base")
        self.robot_geoms = np.flatnonzero(root == base)
        if not config.show_robot:
            self.model.geom_group[self.robot_geoms] = HIDDEN_GROUP
            self.model.site_group[:] = HIDDEN_GROUP     # markers (the robot's TCP / mount sites), no surfaces

    @property
    def num_instances(self) -> int:
        """Instance ids including 0 (structure)."""
        return len(self.class_ids)

    def object_instance(self, k: int) -> int:
        """Instance id of ``task_scene.objects[k]``."""
        if not 0 <= k < len(self.task_scene.objects):
            raise ValueError(f"object index {k} out of range 0..{len(self.task_scene.objects) - 1}")
        return k + 1

    @property
    def container_instance(self) -> int:
        return len(self.task_scene.objects) + 1


class TaskViewRenderer(ViewRenderer):
    """ViewRenderer of a :class:`TaskViewScene` at the state of a trial (module docstring).

    Args:
      scene: a TaskViewScene or a TaskScene (wrapped with ``config``); width, height: pixels.
    """

    def __init__(self, scene, width: int, height: int, config: TaskViewConfig = TaskViewConfig()):
        if isinstance(scene, TK.TaskScene):
            scene = TaskViewScene(scene, config)
        super().__init__(scene, width, height, scene.config.shadows)

    def sync(self, data: mujoco.MjData) -> "TaskViewRenderer":
        """Takes the state (qpos) of ``data`` (the trial's MjData of the same task model)."""
        if data.qpos.shape != self.data.qpos.shape:
            raise ValueError(f"data: qpos {data.qpos.shape} does not match the task model's {self.data.qpos.shape}")
        self.data.qpos[:] = data.qpos
        mujoco.mj_kinematics(self.scene.model, self.data)
        return self
