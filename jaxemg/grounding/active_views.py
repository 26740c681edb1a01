"""Active view acquisition (paper, "Active View Acquisition"): where to move the wrist camera.

From the first wrist view, :func:`plan_views` picks K (= 4) IK-feasible wrist-camera poses:

1. :func:`coarse_support` (coarse_support.py): the target's rough 3D support from the first
   view's CLIP relevance and point map, and that view's surface points as occluders;
2. :func:`candidate_poses` (here): look-at camera poses on rings (azimuth x elevation x
   distance) around the support centroid; :func:`camera_ik` (camera_ik.py): IK of each camera
   pose with the base fixed; the *achieved* pose (FK of the solution) is what gets scored and
   returned;
3. :func:`support_visibility` (view_visibility.py): which support points each candidate sees,
   against a coarse z-buffer of the occluders;
4. :func:`greedy_select` (view_selection.py): K greedy argmax steps of
   J(v) = lambda_cov C_sem + lambda_par C_par - lambda_move C_move (coverage, new viewing
   directions and coverage, joint-space motion).

Frames: world z up; cameras OpenCV (x right, y down, z forward), ``T_cw`` world-to-camera;
metres and radians. The array math is JAX (jit, vmap over candidates); :func:`plan_views` and
:func:`candidate_poses` are numpy glue. Config: :class:`jaxemg.grounding.config.ViewPlanConfig`.
"""
from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxemg import views as V
from jaxemg.grounding.camera_ik import CameraIK, camera_ik, fk_camera_T_cw
from jaxemg.grounding.coarse_support import CoarseSupport, coarse_support, subsample
from jaxemg.grounding.config import GroundingConfig, ViewPlanConfig
from jaxemg.grounding.view_selection import TERM_NAMES, Selection, greedy_select, normalize_term
from jaxemg.grounding.view_visibility import candidate_visibility, support_visibility, zbuffer_shape

F32 = jnp.float32


def candidate_poses(centroid, base_pos=None, cfg: ViewPlanConfig = ViewPlanConfig()) -> tuple[np.ndarray, np.ndarray]:
    """Look-at wrist-camera poses on rings around ``centroid`` (image up towards world +z).

    Args:
      centroid: (3,) world point looked at, m; base_pos: (3,) robot base (azimuth 0 points from
        the centroid towards it; None = world origin).
    Returns:
      (T_cw (C, 4, 4) float64 OpenCV world-to-camera, params (C, 3) [azimuth_deg, elevation_deg,
      distance]) with C = |azimuths| x |elevations| x |distances| (azimuth slowest).
    """
    c = np.asarray(centroid, np.float64)
    b = np.zeros(3) if base_pos is None else np.asarray(base_pos, np.float64)
    a0 = math.atan2(b[1] - c[1], b[0] - c[0])
    poses, params = [], []
    for az in cfg.azimuths_deg:
        for el in cfg.elevations_deg:
            for d in cfg.distances:
                a, e = a0 + math.radians(az), math.radians(el)
                eye = c + d * np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
                poses.append(V.look_at(eye, c))
                params.append((az, el, d))
    return np.stack(poses), np.asarray(params, np.float64)


@struct.dataclass
class ViewPlan:
    """Planned views (numpy). T_cw: (K, 4, 4) achieved OpenCV world-to-camera of the chosen views
    (rows of invalid picks are the identity); q: (K, 6) joint targets, rad; index: (K,) candidate
    index (-1 none); ok: (K,) bool; score: (K,) J; terms / terms_raw: (K, 3) [C_sem, C_par,
    C_move] normalized / raw; num_candidates, num_feasible: ints; support: :class:`CoarseSupport`;
    candidates: :class:`CameraIK` of all candidates; targets: (C, 4, 4) requested candidate poses;
    visible: (C, N_s) bool support visibility per candidate."""

    T_cw: np.ndarray
    q: np.ndarray
    index: np.ndarray
    ok: np.ndarray
    score: np.ndarray
    terms: np.ndarray
    terms_raw: np.ndarray
    num_candidates: int = struct.field(pytree_node=False)
    num_feasible: int = struct.field(pytree_node=False)
    support: CoarseSupport
    candidates: CameraIK
    targets: np.ndarray
    visible: np.ndarray


def _cluster_centres(points: np.ndarray, valid: np.ndarray, radius: float, camera: np.ndarray):
    """Greedy spatial clusters of the valid support points (seed = the remaining point nearest
    to ``camera``, members within ``radius`` of it), nearest cluster first: [(centre (3,) =
    the members' mean, members (N_s,) bool)]."""
    left = np.asarray(valid, bool).copy()
    out = []
    while left.any():
        idx = np.flatnonzero(left)
        seed = points[idx[np.argmin(np.linalg.norm(points[idx] - camera, axis=1))]]
        mem = left & (np.linalg.norm(points - seed, axis=1) <= radius)
        out.append((points[mem].mean(0).astype(np.float64), mem))
        left &= ~mem
    return out


def plan_views(first_view: V.Views, clip_map, e_pos, e_neg, q_current, base_pos=None, base_quat=None,
               cfg: ViewPlanConfig = ViewPlanConfig(), grounding: GroundingConfig = GroundingConfig(),
               masks=None) -> ViewPlan:
    """Plans ``cfg.num_views`` wrist views from the first one (module docstring, steps 1-4).

    Args:
      first_view: one-view :class:`Views` (world frame; K is used for every candidate).
      clip_map: (1, h, w, Dc) CLIP map of it; e_pos: (Dc,); e_neg: (M, Dc); masks: (1, h, w)
        segment ids of the map or None (:func:`coarse_support`).
      q_current: (6,) arm joints at the first view, rad.
      base_pos: (3,) fixed Go2 base position, m; base_quat: (4,) wxyz (None = origin / identity).
    Returns:
      :class:`ViewPlan`. With an empty support the rings are centred on the first view's surface
      point at the image centre (or 0.4 m along its optical axis) and C_sem is 0 for all. When
      no candidate around the support centroid is IK-feasible, the rings are centred on the
      support's spatial clusters in turn (nearest to the first camera first) until one is.
    """
    cfg = cfg.validate()
    sup = coarse_support(first_view, clip_map, e_pos, e_neg, cfg, grounding, masks)
    T1 = np.asarray(first_view.T_cw[0], np.float64)
    R_wc1, c1 = T1[:3, :3].T, -T1[:3, :3].T @ T1[:3, 3]
    centroid = np.asarray(sup.centroid, np.float64)
    if bool(sup.empty):
        H, W = first_view.height, first_view.width
        d = float(first_view.depth[0, H // 2, W // 2])
        centroid = np.asarray(first_view.points[0, H // 2, W // 2], np.float64) if d > 0 \
            else c1 + 0.4 * R_wc1[:, 2]
    targets, _ = candidate_poses(centroid, base_pos, cfg)
    ik = camera_ik(targets, q_current, base_pos, base_quat, cfg)
    if not bool(np.any(np.asarray(ik.feasible))) and not bool(sup.empty):
        # Nothing reachable around the centroid (e.g. the support is a photo of the target far
        # behind it, and the robust step kept the photo): try the spatial clusters of the support
        # without the robust step, nearest to the camera first, scoring that cluster only.
        full = coarse_support(first_view, clip_map, e_pos, e_neg, cfg,
                              dataclasses.replace(grounding, outlier_radius=None), masks)
        for c, members in _cluster_centres(np.asarray(full.points), np.asarray(full.valid),
                                           grounding.cluster_radius, c1):
            t2, _ = candidate_poses(c, base_pos, cfg)
            ik2 = camera_ik(t2, q_current, base_pos, base_quat, cfg)
            if bool(np.any(np.asarray(ik2.feasible))):
                centroid, targets, ik = c, t2, ik2
                sup = full.replace(valid=jnp.asarray(members), centroid=jnp.asarray(c, F32))
                break
    K = jnp.asarray(first_view.K[0], F32)
    T_wc = V.invert_rigid(ik.T_cw)
    vis = candidate_visibility(sup, ik.T_cw, K, first_view.width, first_view.height, cfg)
    sel = greedy_select(vis, sup.valid, T_wc[:, :3, 3], ik.q, ik.feasible, jnp.asarray(q_current, F32),
                        jnp.asarray(c1, F32), jnp.asarray(centroid, F32), cfg)
    idx = np.asarray(sel.index)
    ok = np.asarray(sel.ok)
    take = np.maximum(idx, 0)
    T = np.where(ok[:, None, None], np.asarray(ik.T_cw)[take], np.eye(4, dtype=np.float32))
    q = np.where(ok[:, None], np.asarray(ik.q)[take], np.asarray(q_current, np.float32))
    return ViewPlan(T_cw=T, q=q, index=idx, ok=ok, score=np.asarray(sel.score), terms=np.asarray(sel.terms),
                    terms_raw=np.asarray(sel.terms_raw), num_candidates=len(targets),
                    num_feasible=int(np.sum(np.asarray(ik.feasible))), support=sup, candidates=ik,
                    targets=targets, visible=np.asarray(vis))


__all__ = ("TERM_NAMES", "CoarseSupport", "subsample", "coarse_support",
           "candidate_poses", "CameraIK", "fk_camera_T_cw", "camera_ik", "zbuffer_shape",
           "support_visibility", "candidate_visibility", "Selection", "normalize_term", "greedy_select", "ViewPlan",
           "plan_views")
