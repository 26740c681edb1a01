"""Simulated scenes for grounding and splatting: procedural MuJoCo tabletop scenes rendered to
:class:`jaxemg.views.Views` (VGGT's output convention).

Files:
  objects.py  household-like objects (banana, bottle, bowl, basket, book, plush toy; cube,
              cylinder and mug distractors) from MuJoCo primitives and procedural meshes,
              randomized from a numpy Generator; the class vocabulary ``CLASS_NAMES``.
  scenes.py   ``SceneConfig`` and ``make_tabletop_scene(seed, config) -> Scene``: table /
              platform (0.30, 0.60, 0.75 m) / floor, a target, distractors without overlap, an
              optional photo display; per-instance ground truth.
  render.py   ``render_views(scene, cameras, width, height) -> Views`` (RGB, metric z-depth,
              instance masks, K from fovy, OpenCV T_cw), wrist-camera look-at poses and the
              arm's wrist-camera pose from joint angles.

Nothing is imported here (``mujoco`` loads with ``scenes``/``render``).
"""
