"""Simulation: procedural MuJoCo tabletop scenes for grounding and splatting (rendered to
:class:`jaxemg.views.Views`, VGGT's output convention), and the manipulation tasks with their
scripted expert, demonstrations and ground-truth cues.

Files:
  geometry_np.py      float64 numpy rotations for MuJoCo specs (quat_to_rot, yaw_quat, yaw_rot,
                      z_to_quat, to_yaw_frame).
  object_classes.py   the class vocabulary ``CLASS_NAMES`` (target and distractor classes).
  objects.py          object descriptions: ``ObjectModel`` = class name + ``Part`` geoms
                      (+ ``Texture``), with their bounds.
  object_builders.py  household-like objects (banana, bottle, bowl, basket, book, plush toy;
                      cube, cylinder and mug distractors) from MuJoCo primitives and procedural
                      meshes, randomized from a numpy Generator (``make_object``).
  meshes.py           procedural meshes (``revolved_shell``: the bowl).
  mjspec_objects.py   ``add_object`` / ``add_texture_material``: objects into a ``mujoco.MjSpec``.
  photo_display.py    the photo display picturing the target (a planar distractor).
  scenes.py   ``SceneConfig`` and ``make_tabletop_scene(seed, config) -> Scene``: table /
              platform (0.30, 0.60, 0.75 m) / floor, a target, distractors without overlap, an
              optional photo display; per-instance ground truth.
  render.py   ``render_views(scene, cameras, width, height) -> Views`` (RGB, metric z-depth,
              instance masks, K from fovy, OpenCV T_cw), wrist-camera look-at poses and the
              arm's wrist-camera pose from joint angles.
  tasks.py    the four manipulation tasks (banana->bowl, bottle->basket, ordered toy/banana/bottle
              ->bowl, cluttered banana->bowl): fixed-base Go2 + arm at a table, free objects
              from object_builders.py, success detectors (in footprint, below rim, released, order).
  expert.py   scripted IK-waypoint expert (approach, grasp, lift, move, place, retreat),
              recording 30 Hz joint targets + gripper, wrist RGB and proprioception.
  oracle_cues.py  ground-truth cues from the simulator (target / object masks, classes, r_t):
              the stand-in for grounding in demos and the "oracle" cue source of trials.
  task_views.py   the robot's grounding views of a task scene.
  demos.py    demo files (.npz per episode + metadata) and the generator CLI
              (python -m jaxemg.sim.demos) with the expert's success rate per task.

Nothing is imported here (``mujoco`` loads with ``scenes``/``render``).
"""
