"""Offscreen rendering of :class:`~jaxemg.sim.scenes.Scene` s to :class:`~jaxemg.views.Views`.

:func:`render_views` (or a reusable :class:`ViewRenderer`) renders, per camera, RGB, depth and
MuJoCo's segmentation with C MuJoCo's ``mujoco.Renderer``:

* Cameras are OpenCV poses ``T_cw`` (world-to-camera; x right, y down, z forward) with
  intrinsics ``K``. The scene's movable world camera ``"jaxemg_view"`` is moved to each pose:
  MuJoCo cameras look along their -z with +y up, so ``R_mj = R_cv @ diag(1, -1, -1)`` with
  ``R_cv = T_cw[:3, :3].T`` (camera-to-world) and position ``-R_cv @ T_cw[:3, 3]``.
* MuJoCo cameras have square pixels and the principal point at the image centre, set by the
  vertical field of view: ``fy = fx = (H/2) / tan(fovy/2)``, ``(cx, cy) = (W/2, H/2)``
  (:func:`jaxemg.views.intrinsics_from_fov`); other intrinsics raise ValueError.
* Depth: ``Renderer.enable_depth_rendering()`` (mujoco 4.0.1) undoes the OpenGL projection and
  returns the linear eye-space depth, i.e. the z-depth along the optical axis in metres (not
  the distance along the ray); tests/test_sim_scenes.py checks it on a table top seen
  straight on and obliquely. Pixels that see no geom get depth 0.
* Segmentation: ``enable_segmentation_rendering()`` gives (object id, object type) per pixel;
  geom ids map to instance ids through ``scene.geom_instance``: masks are -1 (no surface),
  0 (structure: floor, table, platform), k >= 1 (object instance k). MuJoCo renders depth and
  segmentation without multisampling, so every pixel is the surface at its centre.
* ``conf`` = :data:`jaxemg.views.SYNTHETIC_CONF` where a surface is seen, else 0;
  ``points`` = :func:`jaxemg.views.unproject` of the depth.

Camera placement helpers: :func:`wrist_camera_poses` (look-at poses on a ring around a target,
0.3-0.6 m away like a wrist camera) and :func:`arm_camera_pose` (the wrist camera of the arm at
joint angles q, from :func:`jaxemg.robot.arm_kinematics.forward_kinematics`; the robot itself
is not part of the scene).

OpenGL: every renderer here is an :class:`OffscreenRenderer`, which selects and checks
MuJoCo's backend first (:func:`jaxemg.gl.ensure_gl`; failures raise
:class:`jaxemg.gl.RenderError`).
"""
from __future__ import annotations

import math
import numpy as np

from jaxemg import gl, views as V

_FLIP = np.diag([1.0, -1.0, -1.0])  # OpenCV <-> MuJoCo camera axes
RENDER_MODES = ("rgb", "depth", "segmentation")


class OffscreenRenderer:
    """The one MuJoCo offscreen renderer of jaxemg (C MuJoCo's ``mujoco.Renderer``): grounding
    views, demos and trials (wrist camera), ground-truth cue masks and evaluation videos.

    Construction selects the OpenGL backend (:func:`jaxemg.gl.ensure_gl`), grows ``model``'s
    offscreen framebuffer to at least ``width`` x ``height`` (edits ``model.vis.global_`` in
    place; no effect on physics) and creates the renderer; :class:`jaxemg.gl.RenderError`
    naming ``MUJOCO_GL`` on failure. Keeps its GL context: close it (or use ``with``).
    ``shadows``: draw shadows in RGB images.
    """

    def __init__(self, model, width: int, height: int, shadows: bool = True):
        gl.ensure_gl()
        import mujoco

        self._mj = mujoco
        self.model, self.width, self.height, self.shadows = model, int(width), int(height), bool(shadows)
        g = model.vis.global_
        g.offwidth, g.offheight = max(g.offwidth, self.width), max(g.offheight, self.height)
        try:
            self.renderer = mujoco.Renderer(model, self.height, self.width)
        except Exception as e:
            raise gl.renderer_error(e) from None

    def render(self, data, camera, mode: str = "rgb", decorate=None) -> np.ndarray:
        """One image of ``data``'s state from ``camera`` (a camera id or name of the model, or a
        ``mujoco.MjvCamera``), a new array:

          "rgb"           (H, W, 3) uint8
          "depth"         (H, W) float32 metric z-depth, m (inf / far where nothing is hit)
          "segmentation"  (H, W, 2) int32: object id, object type (mjtObj) per pixel; id -1 = none

        ``decorate``: optional function of the ``mujoco.MjvScene``, called after the scene is
        updated and before it is drawn (extra geoms, e.g. a notional platform).
        """
        if mode not in RENDER_MODES:
            raise ValueError(f"render mode {mode!r}: use one of {', '.join(RENDER_MODES)}")
        r = self.renderer
        if mode == "depth":
            r.enable_depth_rendering()
        elif mode == "segmentation":
            r.enable_segmentation_rendering()
        r.update_scene(data, camera=camera)
        r.scene.flags[self._mj.mjtRndFlag.mjRND_SHADOW] = int(self.shadows and mode == "rgb")
        if decorate is not None:
            decorate(r.scene)
        out = r.render().copy()
        r.disable_depth_rendering()
        r.disable_segmentation_rendering()
        return out

    def close(self) -> None:
        if getattr(self, "renderer", None) is not None:
            self.renderer.close()
            self.renderer = None

    def __enter__(self) -> "OffscreenRenderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ----------------------------------------------------------------------------- cameras


def fovy_from_K(K, width: int, height: int, tol: float = 1e-3) -> float:
    """Vertical field of view (degrees) of a MuJoCo camera with intrinsics ``K``.

    Raises ValueError unless fx = fy (relative ``tol``), zero skew and principal point at
    (W/2, H/2) (``tol`` pixels): the only intrinsics a MuJoCo camera can have.
    """
    K = np.asarray(K, np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"K: expected (3, 3), got {K.shape}")
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    if not (fx > 0 and abs(fx - fy) <= tol * fy and abs(K[0, 1]) <= tol
            and abs(cx - width / 2) <= tol and abs(cy - height / 2) <= tol):
        raise ValueError(f"K: MuJoCo cameras need fx == fy, zero skew and the principal point at "
                         f"(W/2, H/2) = ({width / 2}, {height / 2}); got fx={fx}, fy={fy}, "
                         f"skew={K[0, 1]}, cx={cx}, cy={cy}")
    return math.degrees(2.0 * math.atan(0.5 * height / fy))


def mujoco_camera_pose(T_cw) -> tuple[np.ndarray, np.ndarray]:
    """(position (3,), quaternion wxyz (4,)) of a MuJoCo camera equal to the OpenCV ``T_cw``."""
    import mujoco

    T = np.asarray(T_cw, np.float64)
    V.check_rigid(T, "T_cw")
    R_cv = T[:3, :3].T
    pos = -R_cv @ T[:3, 3]
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, (R_cv @ _FLIP).reshape(9))
    return pos, q


def camera_list(cameras, width: int, height: int, fovy: float | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
    """Normalizes ``cameras`` to a list of (K (3,3) float32, T_cw (4,4) float64).

    ``cameras``: a sequence of (K, T_cw) pairs, or T_cw poses ((4,4), (V,4,4) or a list of
    (4,4)) with the intrinsics from ``fovy`` (degrees; default the arm's wrist camera, ``ARM.camera_fovy``).
    """
    bare = (isinstance(cameras, (list, tuple)) and len(cameras) > 0
            and tuple(getattr(cameras[0], "shape", ())) == (4, 4))
    if bare or isinstance(cameras, np.ndarray) or (hasattr(cameras, "shape") and not isinstance(cameras, (list, tuple))):
        poses = np.asarray(cameras, np.float64)
        if poses.shape == (4, 4):
            poses = poses[None]
        if poses.ndim != 3 or poses.shape[1:] != (4, 4):
            raise ValueError(f"cameras: expected T_cw poses (V,4,4) or a list of (K, T_cw), got {poses.shape}")
        K = V.intrinsics_from_fov(_default_fovy() if fovy is None else fovy, width, height)
        return [(K, T) for T in poses]
    out = []
    for i, cam in enumerate(cameras):
        if len(cam) != 2:
            raise ValueError(f"cameras[{i}]: expected a (K, T_cw) pair")
        K, T = np.asarray(cam[0], np.float32), np.asarray(cam[1], np.float64)
        if T.shape != (4, 4):
            raise ValueError(f"cameras[{i}]: T_cw must be (4, 4), got {T.shape}")
        out.append((K, T))
    if not out:
        raise ValueError("cameras: empty")
    return out


def _default_fovy() -> float:
    from jaxemg.robot.arm_params import ARM
    return float(ARM.camera_fovy)


def wrist_camera_K(width: int, height: int) -> np.ndarray:
    """(3, 3) float32 intrinsics of the arm's wrist camera (``ARM.camera_fovy``) at this size."""
    return V.intrinsics_from_fov(_default_fovy(), width, height)


def wrist_camera_poses(target, num_views: int = 4, distance=(0.3, 0.6), elevation_deg=(30.0, 70.0),
                       azimuth_deg: float = 180.0, azimuth_span_deg: float = 360.0,
                       rng: np.random.Generator | None = None) -> np.ndarray:
    """Look-at poses around ``target``, like a wrist camera hovering over an object.

    Camera j sits at azimuth ``azimuth_deg - span/2 + (j + 0.5) span / num_views`` (degrees about
    world z, 0 = +x; the default centre 180 puts the first views on the robot side, -x), at a
    distance and elevation (above the horizontal) from ``target``, looking at the target with
    the image's up towards world +z. Without ``rng``: the mid distance and mid elevation; with
    ``rng``: uniform in the ranges, azimuth jittered by up to half a slot.

    Returns:
      (num_views, 4, 4) float64 OpenCV world-to-camera transforms.
    """
    target = np.asarray(target, np.float64)
    d_lo, d_hi = (distance, distance) if np.isscalar(distance) else distance
    e_lo, e_hi = (elevation_deg, elevation_deg) if np.isscalar(elevation_deg) else elevation_deg
    slot = azimuth_span_deg / num_views
    poses = []
    for j in range(num_views):
        az = azimuth_deg - azimuth_span_deg / 2 + (j + 0.5) * slot
        if rng is None:
            d, el = 0.5 * (d_lo + d_hi), 0.5 * (e_lo + e_hi)
        else:
            d, el = rng.uniform(d_lo, d_hi), rng.uniform(e_lo, e_hi)
            az += rng.uniform(-0.5, 0.5) * slot
        a, e = math.radians(az), math.radians(el)
        eye = target + d * np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
        poses.append(V.look_at(eye, target))
    return np.stack(poses)


def arm_camera_pose(q, base_pos=None, base_quat=None) -> np.ndarray:
    """(4, 4) float64 OpenCV world-to-camera transform of the wrist camera at arm joints ``q``.

    Args:
      q: (6,) arm joint angles J1..J6, radians.
      base_pos: (3,) Go2 base position in the world, metres (None = origin).
      base_quat: (4,) base orientation wxyz (None = identity).
    """
    from jaxemg.robot.arm_kinematics import forward_kinematics

    fk = forward_kinematics(np.asarray(q, np.float32),
                            None if base_pos is None else np.asarray(base_pos, np.float32),
                            None if base_quat is None else np.asarray(base_quat, np.float32))
    R = np.asarray(fk.cam_rot, np.float64)
    U, _, Vt = np.linalg.svd(R)  # re-orthonormalize the float32 rotation
    R = U @ Vt
    c = np.asarray(fk.cam_pos, np.float64)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R.T, -R.T @ c
    return T


# ----------------------------------------------------------------------------- rendering


class ViewRenderer:
    """Renders views of one scene at a fixed image size (keeps its GL context; close it)."""

    def __init__(self, scene, width: int, height: int, shadows: bool | None = None):
        import mujoco

        self._mj = mujoco
        self.scene, self.width, self.height = scene, int(width), int(height)
        if shadows is None:
            shadows = getattr(scene.config, "shadows", True)
        self.shadows = bool(shadows)
        self.offscreen = OffscreenRenderer(scene.model, self.width, self.height, self.shadows)
        self.data = mujoco.MjData(scene.model)
        mujoco.mj_kinematics(scene.model, self.data)
        self.cam = scene.view_camera
        # instance id of every (object id) for geoms; -1 stays "no surface"
        self._geom_instance = np.asarray(scene.geom_instance, np.int32)

    def _set_camera(self, K, T_cw) -> None:
        m = self.scene.model
        pos, quat = mujoco_camera_pose(T_cw)
        m.cam_pos[self.cam], m.cam_quat[self.cam] = pos, quat
        m.cam_fovy[self.cam] = fovy_from_K(K, self.width, self.height)
        self._mj.mj_camlight(m, self.data)

    def _render(self, mode: str) -> np.ndarray:
        return self.offscreen.render(self.data, self.cam, mode)

    def render_one(self, K, T_cw, rgb: bool = True) -> dict[str, np.ndarray]:
        """Arrays of one view: images (H,W,3), depth (H,W), masks (H,W) (module docstring).
        ``rgb=False`` skips the colour pass (a third of the GL work): depth and masks only."""
        self._set_camera(K, T_cw)
        images = self._render("rgb").astype(np.float32) / 255.0 if rgb else None
        depth = self._render("depth").astype(np.float32)
        seg = self._render("segmentation")
        objid, objtype = seg[..., 0], seg[..., 1]
        is_geom = (objtype == int(self._mj.mjtObj.mjOBJ_GEOM)) & (objid >= 0)
        masks = np.where(objid >= 0, 0, -1).astype(np.int32)
        masks[is_geom] = self._geom_instance[objid[is_geom]]
        hit = masks >= 0
        depth = np.where(hit & np.isfinite(depth), depth, 0.0).astype(np.float32)
        out = {"depth": depth, "masks": masks}
        if images is not None:
            out["images"] = images
        return out

    def render(self, cameras, fovy: float | None = None) -> V.Views:
        """Views of ``cameras`` (see :func:`camera_list`), validated numpy :class:`Views`."""
        cams = camera_list(cameras, self.width, self.height, fovy)
        views = [self.render_one(K, T) for K, T in cams]
        K = np.stack([c[0] for c in cams]).astype(np.float32)
        T = np.stack([c[1] for c in cams]).astype(np.float32)
        depth = np.stack([v["depth"] for v in views])
        return V.Views(
            images=np.stack([v["images"] for v in views]), K=K, T_cw=T, depth=depth,
            points=V.unproject(depth, K, T),
            conf=np.where(depth > 0, np.float32(V.SYNTHETIC_CONF), np.float32(0)).astype(np.float32),
            masks=np.stack([v["masks"] for v in views]), class_ids=self.scene.class_ids,
            class_names=tuple(self.scene.class_names)).validate()

    def close(self) -> None:
        self.offscreen.close()

    def __enter__(self) -> "ViewRenderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def render_views(scene, cameras, width: int, height: int, fovy: float | None = None,
                 shadows: bool | None = None) -> V.Views:
    """Renders ``cameras`` of ``scene`` into :class:`~jaxemg.views.Views` (module docstring).

    Args:
      scene: a :class:`jaxemg.sim.scenes.Scene` (its model's movable camera and offscreen
        framebuffer size are edited in place).
      cameras: a sequence of (K (3,3), T_cw (4,4)) pairs, or T_cw poses (V,4,4) with ``fovy``.
      width, height: image size in pixels.
      fovy: vertical field of view in degrees for bare poses (default: the wrist camera's).
      shadows: override ``scene.config.shadows``.
    """
    with ViewRenderer(scene, width, height, shadows) as r:
        return r.render(cameras, fovy)


__all__ = ("OffscreenRenderer", "fovy_from_K", "mujoco_camera_pose", "camera_list",
                          "wrist_camera_K", "wrist_camera_poses", "arm_camera_pose", "ViewRenderer",
                          "render_views")
