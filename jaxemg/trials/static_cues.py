"""Ground-truth cues in the Gaussian field's format: the ``"oracle_static"`` cue source.

The closed-loop trials' ``"oracle"`` cues (:mod:`jaxemg.sim.oracle_cues`) and the field's
(:class:`jaxemg.trials.gaussian_cues.GaussianCueSource`) differ in what each channel *means*, not
only in quality, so a policy trained to rely on the first misreads the second:

============  ==========================================  ==========================================
field         ``"oracle"`` (live segmentation)            the Gaussian field (and this source)
============  ==========================================  ==========================================
H_t           the current pick where it is now            the target where it was when grounded
O_t           every other task object and the container   any surface (table included) within
                                                          ``CueConfig.occupancy_radius`` of the
                                                          target position, the target excluded
P_t           a fixed colour per class (the bowl green)   the first 3 principal components of the
                                                          scene's CLIP features (table and floor
                                                          included), per scene
alpha         task objects only                           every reconstructed surface
r_t           the object's centre now (moves when held)   the grounded position (static), h*
============  ==========================================  ==========================================

:class:`StaticOracleCueSource` renders the field's definitions from perfect inputs: the scene
as it was at grounding time (``data`` at construction, copied into a render-only model with
the robot hidden, as the grounding views are: :class:`jaxemg.sim.task_views.TaskViewRenderer`),
the object centres of that state as the grounded positions, and the oracle's CLIP vectors per
segment (:class:`jaxemg.features.oracle.OracleFeatures`, the features the field is fitted on)
for P_t, whose principal components are those of the pixels of the first view and of three
look-at views of the target (the field's four views, approximately;
:func:`jaxemg.grounding.cues.semantic_pca`, the field's function; every segment of the scene
gets a colour, unseen ones with a negligible weight). What it leaves out of the field is the
field's error: soft splat edges, holes, features blurred across boundaries, localization error.
Training on these (``python -m jaxemg.trials.field_cues DEMOS --source oracle_static``) and
testing with ``cues="gaussians"`` is issue 31's "train on the cues it will see" at ground-truth
cost.
"""
from __future__ import annotations

import time

import mujoco
import numpy as np

from jaxemg.features.oracle import CLIP_DIM, OracleConfig, OracleFeatures
from jaxemg.grounding import cues as GC
from jaxemg.grounding import pipeline as P
from jaxemg.sim import task_views as TV
from jaxemg.sim.render import arm_camera_pose, wrist_camera_K, wrist_camera_poses
from jaxemg import views as V

RING_VIEWS, RING_SPAN_DEG = 3, 120.0
"""The P_t weights' stand-in for the field's 3 active views: look-at views of the first pick on a
ring arc of this span on the robot's side (:func:`jaxemg.sim.render.wrist_camera_poses`)."""
UNSEEN_WEIGHT = 1e-4
"""Weight (fraction of the surface pixels of the first and the ring views) of a segment none of
those views sees, in the P_t principal components: it gets a colour but does not move them."""


class StaticOracleCueSource:
    """Cues of one trial or demo in the field's format from the ground truth (module docstring).

    Args:
      scene: the TaskScene; data: its MjData at grounding time (copied: later changes of
        ``data`` do not reach the cues); q0: (6,) arm joints of the first view, rad (the P_t
        components, with the ring views); image_size: (H, W) of the policy's images; cue_config: the field's
        :class:`jaxemg.grounding.cues.CueConfig` (``occupancy_radius``); clip_dim: CLIP width.
    Attributes (as GaussianCueSource's): picks, status ("found" for every pick), ground_s,
    view_mode ``"static"``; centres: per pick object its centre at grounding time (3,) world m;
    colours: (S, 3) P_t colour per oracle segment id (0 table, 1.. instances, S - 1 floor).
    """

    view_mode = "static"

    def __init__(self, scene, data: mujoco.MjData, q0, image_size: tuple[int, int],
                 cue_config: GC.CueConfig = GC.CueConfig(), clip_dim: int = CLIP_DIM):
        if len(image_size) != 2 or min(image_size) < 1:
            raise ValueError(f"image_size: expected (H, W) >= 1 px, got {image_size}")
        t0 = time.perf_counter()
        self.scene, self.cue_config = scene, cue_config
        self.H, self.W = (int(x) for x in image_size)
        self.base_pos = np.asarray(scene.base_pos, np.float64)
        self.base_quat = np.asarray(scene.base_quat, np.float64)
        self.picks = [k for k, o in enumerate(scene.objects) if o.role == "pick"]
        self.centres = {k: np.asarray(scene.object_center(data, k), np.float64) for k in self.picks}
        self.status = {k: "found" for k in self.picks}
        depicts = scene.objects[self.picks[0]].class_name if any(o.class_name == "photo" for o in scene.objects) \
            else None
        self.oracle = OracleFeatures(OracleConfig(clip_dim=clip_dim, photo_depicts=depicts))
        self._crouch_below = P.PipelineConfig().crouch_below
        self._renderer = TV.TaskViewRenderer(scene, self.W, self.H, TV.TaskViewConfig(show_robot=False))
        self._renderer.sync(data)
        self._num_instances = len(self._renderer.scene.class_ids)
        self._pose_cache: dict = {}
        # the field's Gaussians come from the first view and 3 views around the target: weight the
        # segments by their pixels in the first view and in RING_VIEWS look-at views of the first pick
        K = wrist_camera_K(self.W, self.H)
        ring = wrist_camera_poses(self.centres[self.picks[0]], RING_VIEWS, azimuth_span_deg=RING_SPAN_DEG)
        views = self._renderer.render([(K, self._camera(q0))] + [(K, T) for T in ring])
        clip, _ = self.oracle.segment_vectors(views)
        seg = self.oracle.segments(views)
        counts = np.bincount(seg[seg >= 0], minlength=len(clip)).astype(np.float64)
        w = counts + UNSEEN_WEIGHT * max(counts.sum(), 1.0)
        self.colours = np.asarray(GC.semantic_pca(clip, w, GC.CueConfig().pca_percentile), np.float32)
        self.ground_s = time.perf_counter() - t0

    def _camera(self, q) -> np.ndarray:
        return arm_camera_pose(np.asarray(q, np.float64), self.base_pos, self.base_quat)

    def _geometry(self, q) -> tuple[np.ndarray, np.ndarray]:
        """(masks (H, W) int32 instance ids, points (H, W, 3) float32 world m) of the wrist view at
        ``q``: depth and segmentation passes only (the cues need no colour), as
        ``TaskViewRenderer.render`` would give them."""
        K = np.asarray(wrist_camera_K(self.W, self.H), np.float32)
        T = np.asarray(self._camera(q), np.float32)
        v = self._renderer.render_one(K, T, rgb=False)
        return v["masks"], V.unproject(v["depth"], K, T)

    def _pose(self, current: int) -> np.ndarray:
        """r_t (4,) of pick ``current`` from the base pose now (cached: it changes only with
        :meth:`move_base`)."""
        key = (current, self.base_pos.tobytes(), self.base_quat.tobytes())
        if key not in self._pose_cache:
            p = self.centres[current]
            mode = np.float32(float(p[2]) < self._crouch_below)
            self._pose_cache[key] = np.asarray(GC.target_pose_cue(
                np.asarray(p, np.float32), mode, np.asarray(self.base_pos, np.float32),
                np.asarray(self.base_quat, np.float32)), np.float32)
        return self._pose_cache[key].copy()

    def move_base(self, base_pos, base_quat) -> None:
        """The base now stands at ``base_pos`` (3,) m / ``base_quat`` (4,) wxyz, world (as
        GaussianCueSource.move_base: the grounded scene stays where it was)."""
        self.base_pos = np.asarray(base_pos, np.float64).reshape(3)
        self.base_quat = np.asarray(base_quat, np.float64).reshape(4)

    def render(self, q, current: int) -> dict[str, np.ndarray]:
        """Cue fields of the wrist camera at arm joints ``q`` (6,) rad for pick object ``current``
        (index into ``scene.objects``): heatmap, occupancy, alpha (H, W), pca (H, W, 3), pose (4,),
        float32 (the keys of :func:`jaxemg.sim.oracle_cues.cue_fields`)."""
        if current not in self.centres:
            raise ValueError(f"current: object {current} is not a pick object ({self.picks})")
        masks, points = self._geometry(q)
        seg = self.oracle.segment_ids(masks, points[..., 2], self._num_instances)
        surface = masks >= 0
        target = masks == current + 1                      # TaskViewScene: objects[k] is instance k + 1
        near = np.linalg.norm(points - self.centres[current], axis=-1) <= self.cue_config.occupancy_radius
        pca = np.where(surface[..., None], self.colours[np.maximum(seg, 0)], 0.0).astype(np.float32)
        return {"heatmap": target.astype(np.float32), "occupancy": (surface & near & ~target).astype(np.float32),
                "pca": pca, "alpha": surface.astype(np.float32), "pose": self._pose(current)}

    def close(self) -> None:
        self._renderer.close()
