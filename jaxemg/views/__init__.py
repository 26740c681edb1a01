"""``Views``: calibrated RGB-D views in VGGT's output convention (one shared definition).

A :class:`Views` holds V views of H x W pixels:

=============  ==================  =====================================================
field          shape / dtype       meaning
=============  ==================  =====================================================
images         (V,H,W,3) float32   RGB in [0, 1]
K              (V,3,3) float32     pinhole intrinsics (fx, fy, cx, cy; zero skew)
T_cw           (V,4,4) float32     OpenCV world-to-camera (x right, y down, z forward)
depth          (V,H,W) float32     z-depth along the optical axis, metres; 0 = no surface
points         (V,H,W,3) float32   world coordinates of each pixel's surface point
conf           (V,H,W) float32     confidence >= 0; 0 = invalid pixel (see below)
masks          (V,H,W) int32       optional instance ids (see below)
class_ids      (I,) int32          optional: class index (into class_names) of instance i
class_names    tuple[str, ...]     optional class vocabulary (static, not a pytree leaf)
=============  ==================  =====================================================

Conventions (shared with VGGT, ``facebookresearch/vggt``; see shared/research/splatting.md s.4):

* Pixel (row i, column j) has its centre at continuous image coordinates (u, v) = (j + 0.5,
  i + 0.5); the image spans [0, W] x [0, H]. A camera point (x, y, z) projects to
  ``u = fx x / z + cx``, ``v = fy y / z + cy``. VGGT's intrinsics put the principal point at
  (W/2, H/2), i.e. the optical axis passes through the image centre, and its current
  ``vggt/utils/geometry.py::depth_to_cam_coords_points`` unprojects pixel centres with the
  same + 0.5 (older VGGT commits used integer pixel coordinates: half a pixel off).
* ``T_cw`` maps world points to camera points: ``X_c = R X_w + t``; VGGT's ``extrinsic``
  (S,3,4) is its top three rows.
* ``conf``: VGGT confidences are ``1 + exp(x) >= 1``. Here 0 marks pixels to ignore (no
  surface, or below a loader's threshold); such pixels have ``depth == 0`` and their ``points``
  are the camera centre (what :func:`unproject` gives for depth 0). :attr:`Views.valid` is
  ``conf > 0 & depth > 0``. Synthetic renders (:mod:`jaxemg.sim.render`) use
  :data:`SYNTHETIC_CONF` (= 1 + 99) for every pixel that sees a surface.
* ``masks``: ``-1`` = no surface (empty background), ``0`` = scene structure (table, floor,
  platform: class ``class_names[class_ids[0]]``, "background" for simulated scenes), ``k >= 1``
  = object instance k. ``class_ids`` has one entry per instance id 0..I-1, so
  ``class_names[class_ids[masks]]`` names every pixel with ``masks >= 0``.
* Scale: VGGT predicts in a normalized space, with the first camera as the world frame (not
  metres); :meth:`Views.scaled` applies a known metric scale.

:class:`Views` is a ``flax.struct`` dataclass (a pytree; jit-friendly). Construction does not
validate (it also runs under tracing); call :meth:`Views.validate` on concrete arrays; every
constructor in this package does.

Modules (everything is importable from ``jaxemg.views``):

  container.py      Views (fields, validation, select / downsample / scale, .npz save),
                    load_npz, concat_views, select_views, SYNTHETIC_CONF.
  cameras.py        intrinsics_from_fov, look_at (the one look-at: OpenCV world-to-camera).
  projection.py     pixel_grid, unproject (depth -> world points), project (world -> pixels).
  rigid.py          invert_rigid, check_rigid, nearest_rigid (rigid 4 x 4 transforms).
  coverage_mask.py  coverage: which target pixels some source view saw.
  vggt.py           load_vggt_npz: a VGGT run's saved predictions -> Views.
  backend.py        array_module: numpy or jax, following the inputs.
"""
from jaxemg.views.backend import array_module
from jaxemg.views.cameras import intrinsics_from_fov, look_at
from jaxemg.views.container import (PER_VIEW_FIELDS, SYNTHETIC_CONF, Views, concat_views, load_npz,
                                    select_views)
from jaxemg.views.coverage_mask import coverage
from jaxemg.views.projection import pixel_grid, project, unproject
from jaxemg.views.rigid import check_rigid, invert_rigid, nearest_rigid
from jaxemg.views.vggt import VGGT_CONF_THRESHOLD, VGGT_OPTIONAL, VGGT_REQUIRED, load_vggt_npz

__all__ = ("Views", "SYNTHETIC_CONF", "PER_VIEW_FIELDS", "load_npz", "concat_views", "select_views",
           "intrinsics_from_fov", "look_at", "pixel_grid", "unproject", "project", "invert_rigid",
           "check_rigid", "nearest_rigid", "coverage", "VGGT_CONF_THRESHOLD", "VGGT_REQUIRED",
           "VGGT_OPTIONAL", "load_vggt_npz", "array_module")
