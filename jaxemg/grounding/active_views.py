"""Active view acquisition (paper, "Active View Acquisition"): where to move the wrist camera.

From the first wrist view, :func:`plan_views` picks K (= 4) IK-feasible wrist-camera poses:

1. :func:`coarse_support`: relevance of the first view's CLIP map (:func:`relevance`, the
   grounding's tau / delta / mode; with the view's segment masks the CLIP map is mask-average
   pooled first, :func:`jaxemg.features.pooling.mask_average_pool`, the paper's "combine SAM
   masks": without them the blur of a patch-token map leaks relevance onto the background next
   to the target), the map pixels with s > delta and a valid depth -> world points (the image's
   points sampled at each map pixel's centre, nearest, as the oracle resizes masks); the robust
   step of the localization (points farther than ``grounding.outlier_radius`` from the
   coordinate-wise median dropped, counted in ``outliers``); a fixed capacity N_s, evenly
   subsampled in raster order when more (``overflow``); plus the first view's whole valid point
   map, evenly subsampled to N_o, as the occluder set.
2. :func:`candidate_poses`: look-at camera poses on rings (azimuth x elevation x distance)
   around the support centroid; :func:`camera_ik`: IK of each *camera* pose, with the robot's
   base fixed. Implementation: the camera is rigidly attached to the last link, so the camera
   target (R_wc, c) is turned into the TCP target R_tcp = R_wc R_c^T, p_tcp = c + R_tcp (tcp -
   cam) (last-link offsets of :class:`ArmParams`) and solved by the tested
   :func:`solve_ik` (full pose) from several seeds (the current q, ``ik_seeds``' fixed ones,
   random ones); the errors are then measured on the camera frame of the FK of each solution
   and the feasible solution (limits, < 1 cm, < 5 deg) closest to the current q in joint space
   is kept. The *achieved* pose (FK of the solution) is what gets scored and returned. With
   ``min_height_above_top`` set, feasible candidates whose camera centre is below the coarse
   support's top + that margin are dropped (kept all if none is that high).
3. :func:`support_visibility`: a support point is seen by a camera if it projects inside the
   image, at z-depth > ``near``, and is not behind the occluder cloud: occluder points are
   projected into a coarse z-buffer (``zbuffer_width`` cells wide, min depth per cell) and the
   point must have z <= zbuf + depth_tol + depth_rel_tol z in its cell (its own surface is in
   the occluder set, so it is never hidden by itself). Only surfaces the first view saw can
   occlude (what it did not see is unknown).
4. :func:`greedy_select`: K greedy argmax steps of
   J(v) = lambda_cov C_sem + lambda_par C_par - lambda_move C_move, where
   C_sem(v)  = fraction of valid support points visible from v;
   C_par(v)  = w min_s angle(d_v, d_s) / pi + (1 - w) * (fraction of support points visible
               from v and from none of the views chosen so far), d = unit direction from the
               centroid to the camera centre, s over the first view and the chosen views
               (w = ``par_direction_weight``): new viewing directions (the angle, not 1 - cos,
               so that 25 deg apart is not nearly "the same"), and coverage that the plan does
               not have yet (the first view is not counted there: it saw every support point by
               construction). The coarse support is the surface the first view saw, so only
               the direction part can reward views of the sides it did not see;
   C_move(v) = |q_v - q_prev| (rad, Euclidean in joint space), q_prev = the current q for the
               first pick, then the previously chosen view's q (the arm visits them in order).
   Each term is normalized over the still available feasible candidates
   (:func:`normalize_term`: divided by its maximum by default, or min-max); chosen views are never picked again; candidates with
   raw C_sem < ``min_sem_coverage`` are eligible only when no other feasible one is left.

Frames: world z up; cameras OpenCV (x right, y down, z forward), ``T_cw`` world-to-camera;
metres and radians. The array math is JAX (jit, vmap over candidates); :func:`plan_views` and
:func:`candidate_poses` are numpy glue. Config: :class:`jaxemg.grounding.config.ViewPlanConfig`.
"""
from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxemg import views as V
from jaxemg.features.pooling import mask_average_pool
from jaxemg.features.types import nearest_pixel_index
from jaxemg.grounding.config import GroundingConfig, ViewPlanConfig
from jaxemg.grounding.relevance import relevance
from jaxemg.precision import highest_precision
from jaxemg.robot import arm_kinematics as ak
from jaxemg.robot.arm_params import ARM
from jaxemg.robot.transforms import camera_rotation

F32 = jnp.float32
TERM_NAMES = ("C_sem", "C_par", "C_move")


# ----------------------------------------------------------------------------- coarse support


@struct.dataclass
class CoarseSupport:
    """Rough 3D target support from the first view (world frame, metres).

    points: (N_s, 3) support points; valid: (N_s,) bool; count: () int32 support pixels before
    subsampling (after the robust step); outliers: () int32 pixels the robust step dropped; overflow: () bool (count > N_s: evenly subsampled); empty: () bool (count == 0);
    centroid: (3,) mean of the valid points (0 if empty); radius: () largest distance of a valid
    point to the centroid; occluders: (N_o, 3) first-view surface points; occluder_valid:
    (N_o,) bool; relevance: (h, w) per-map-pixel relevance s.
    """

    points: jax.Array
    valid: jax.Array
    count: jax.Array
    outliers: jax.Array
    overflow: jax.Array
    empty: jax.Array
    centroid: jax.Array
    radius: jax.Array
    occluders: jax.Array
    occluder_valid: jax.Array
    relevance: jax.Array


def subsample(mask: jax.Array, capacity: int) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Deterministic fixed-capacity selection of the True entries of ``mask``.

    Args:
      mask: (N,) bool; capacity: S (static).
    Returns:
      (idx (S,) int32 indices into mask, valid (S,) bool, count () int32 = sum(mask)). The n True
      entries in index order; if n > S, entries floor(j n / S), j = 0..S-1 of them (evenly spread).
    """
    n = jnp.sum(mask).astype(jnp.int32)
    order = jnp.argsort(jnp.logical_not(mask).astype(jnp.int32), stable=True)
    j = jnp.arange(capacity)
    spread = jnp.floor(j.astype(F32) * (n.astype(F32) / capacity)).astype(jnp.int32)
    pos = jnp.where(n > capacity, jnp.minimum(spread, n - 1), j)
    idx = order[jnp.clip(pos, 0, mask.shape[0] - 1)].astype(jnp.int32)
    return idx, j < n, n


@functools.partial(jax.jit, static_argnames=("tau", "delta", "mode", "outlier_radius",
                                             "support_capacity", "occluder_capacity"))
@highest_precision
def _coarse_support(points, valid, clip, e_pos, e_neg, tau, delta, mode, outlier_radius,
                    support_capacity, occluder_capacity):
    H, W = valid.shape
    h, w, D = clip.shape
    ri, ci = nearest_pixel_index(H, W, h, w)
    p_map = points[ri][:, ci].reshape(h * w, 3)
    v_map = valid[ri][:, ci].reshape(h * w)
    s = relevance(clip.reshape(h * w, D), e_pos, e_neg, tau=tau, mode=mode)
    sel = (s > delta) & v_map
    n_raw = jnp.sum(sel).astype(jnp.int32)
    if outlier_radius is not None:
        med = jnp.nanmedian(jnp.where(sel[:, None], p_map, jnp.nan), axis=0)
        sel = sel & (jnp.linalg.norm(p_map - med, axis=-1) <= outlier_radius)
    idx, ok, n = subsample(sel, support_capacity)
    pts = p_map[idx]
    wts = ok.astype(F32)
    centroid = jnp.sum(pts * wts[:, None], 0) / jnp.maximum(jnp.sum(wts), 1.0)
    radius = jnp.max(jnp.where(ok, jnp.linalg.norm(pts - centroid, axis=-1), 0.0))
    oidx, ook, _ = subsample(valid.reshape(H * W), occluder_capacity)
    return CoarseSupport(points=pts, valid=ok, count=n, outliers=n_raw - n, overflow=n > support_capacity, empty=n == 0,
                         centroid=centroid, radius=radius, occluders=points.reshape(H * W, 3)[oidx],
                         occluder_valid=ook, relevance=s.reshape(h, w))


def coarse_support(first_view: V.Views, clip_map, e_pos, e_neg, cfg: ViewPlanConfig = ViewPlanConfig(),
                   grounding: GroundingConfig = GroundingConfig(), masks=None) -> CoarseSupport:
    """Coarse target support of the first view (module docstring, step 1).

    Args:
      first_view: :class:`Views` with exactly one view (points (1,H,W,3) world, conf, depth).
      clip_map: (1, h, w, Dc) or (h, w, Dc) CLIP map of that view (e.g. ``FeatureMaps.clip``).
      e_pos: (Dc,) text embedding of the target phrase; e_neg: (M, Dc) negatives.
      cfg: capacities; grounding: tau, delta, relevance mode and outlier_radius.
      masks: (1, h, w) or (h, w) int segment ids of the map (``FeatureMaps.masks``; -1 = none)
        to mask-average pool the CLIP map with, or None to use it as is.
    Returns:
      :class:`CoarseSupport` (jax arrays).
    """
    if first_view.num_views != 1:
        raise ValueError(f"coarse_support: expected one view, got {first_view.num_views}")
    clip = jnp.asarray(clip_map, F32)
    clip = clip[0] if clip.ndim == 4 else clip
    if clip.ndim != 3:
        raise ValueError(f"clip_map: expected (1, h, w, D) or (h, w, D), got {clip.shape}")
    if masks is not None:
        m = np.asarray(masks).reshape(clip.shape[:2])
        clip = mask_average_pool(clip[None], m[None])[0]
    return _coarse_support(jnp.asarray(first_view.points[0], F32), jnp.asarray(first_view.valid[0]),
                           clip, jnp.asarray(e_pos, F32), jnp.asarray(e_neg, F32),
                           float(grounding.tau), float(grounding.delta), grounding.relevance_mode,
                           None if grounding.outlier_radius is None else float(grounding.outlier_radius),
                           int(cfg.support_capacity), int(cfg.occluder_capacity))


# ----------------------------------------------------------------------------- candidates + IK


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
class CameraIK:
    """IK of C camera poses. q: (C, 6) rad; T_cw: (C, 4, 4) achieved OpenCV world-to-camera
    (FK of q); pos_err: (C,) m and rot_err: (C,) rad of the camera frame vs the target;
    feasible: (C,) bool (limits, ik_pos_tol, ik_rot_tol)."""

    q: jax.Array
    T_cw: jax.Array
    pos_err: jax.Array
    rot_err: jax.Array
    feasible: jax.Array


@highest_precision
def _tcp_from_camera(R_wc, c):
    """TCP target (pos (3,), rot (3, 3)) whose wrist camera has orientation R_wc and centre c."""
    R_c = jnp.asarray(camera_rotation(ARM.camera_pitch)[1], F32)
    R_tcp = R_wc @ R_c.T
    offset = jnp.asarray(np.subtract(ARM.tcp_pos, ARM.camera_pos), F32)
    return c + R_tcp @ offset, R_tcp


@highest_precision
def fk_camera_T_cw(q, base_pos=None, base_quat=None) -> jax.Array:
    """(4, 4) float32 OpenCV world-to-camera transform of the wrist camera at joints q (6,)."""
    fk = ak.forward_kinematics(q, base_pos, base_quat)
    Rt = fk.cam_rot.T
    top = jnp.concatenate([Rt, -(Rt @ fk.cam_pos)[:, None]], axis=1)
    return jnp.concatenate([top, jnp.asarray([[0.0, 0.0, 0.0, 1.0]], F32)], axis=0)


@functools.partial(jax.jit, static_argnames=("iterations",))
@highest_precision
def _camera_ik(T_cw, seeds, q_ref, base_pos, base_quat, pos_tol, rot_tol, iterations):
    lo, hi = ak.joint_limits()

    def one(T):
        R_wc = T[:3, :3].T
        c = -R_wc @ T[:3, 3]
        p_tcp, R_tcp = _tcp_from_camera(R_wc, c)
        res = jax.vmap(lambda s: ak.solve_ik(p_tcp, s, base_pos, base_quat, R_tcp,
                                             iterations=iterations))(seeds)
        fk = jax.vmap(lambda q: ak.forward_kinematics(q, base_pos, base_quat))(res.q)
        pos_err = jnp.linalg.norm(fk.cam_pos - c, axis=-1)
        _, rot_err = ak.rotation_error(jnp.broadcast_to(R_wc, fk.cam_rot.shape), fk.cam_rot)
        within = jnp.all((res.q >= lo - 1e-6) & (res.q <= hi + 1e-6), axis=-1)
        ok = within & (pos_err < pos_tol) & (rot_err < rot_tol)
        dist = jnp.linalg.norm(res.q - q_ref, axis=-1)
        key = jnp.where(ok, dist, 1e6 + pos_err + 0.1 * rot_err)
        b = jnp.argmin(key)
        q = res.q[b]
        return CameraIK(q=q, T_cw=fk_camera_T_cw(q, base_pos, base_quat), pos_err=pos_err[b],
                        rot_err=rot_err[b], feasible=ok[b])

    return jax.vmap(one)(T_cw)


def camera_ik(T_cw_targets, q_current, base_pos=None, base_quat=None,
              cfg: ViewPlanConfig = ViewPlanConfig()) -> CameraIK:
    """IK of wrist-camera poses with the base fixed (module docstring, step 2).

    Args:
      T_cw_targets: (C, 4, 4) OpenCV world-to-camera targets (world frame).
      q_current: (6,) current arm joints, rad (first seed; ties go to the closest solution).
      base_pos: (3,) Go2 base position, m; base_quat: (4,) wxyz (None = origin / identity).
      cfg: tolerances, seeds and iterations.
    Returns:
      :class:`CameraIK` (jax arrays, leading axis C).
    """
    q_current = jnp.asarray(q_current, F32)
    seeds = jnp.concatenate([q_current[None], ak.ik_seeds(num_random=cfg.ik_random_seeds)], axis=0)
    bp = jnp.zeros(3, F32) if base_pos is None else jnp.asarray(base_pos, F32)
    bq = jnp.asarray([1.0, 0, 0, 0], F32) if base_quat is None else jnp.asarray(base_quat, F32)
    T = jnp.asarray(T_cw_targets, F32)
    c = T.shape[0]
    if T.ndim != 3 or T.shape[1:] != (4, 4) or c == 0:
        raise ValueError(f"T_cw_targets: expected shape (C >= 1, 4, 4), got {tuple(T.shape)}")
    # Pad C to a power of two (>= 16) with copies of the first target: candidate grids of
    # different sizes then share one compiled IK (its compile, ~5-9 s on a 2-core CPU, is most
    # of a small plan's time); the padding rows are dropped.
    width = max(16, 1 << (c - 1).bit_length())
    T = jnp.concatenate([T, jnp.broadcast_to(T[:1], (width - c, 4, 4))]) if width > c else T
    out = _camera_ik(T, seeds, q_current, bp, bq, float(cfg.ik_pos_tol), float(cfg.ik_rot_tol),
                     int(cfg.ik_iterations))
    return jax.tree.map(lambda x: x[:c], out)


# ----------------------------------------------------------------------------- visibility


def zbuffer_shape(width: int, height: int, zbuffer_width: int) -> tuple[int, int]:
    """(gh, gw) of the coarse z-buffer for (width, height) images."""
    gw = int(zbuffer_width)
    return max(1, int(round(gw * height / width))), gw


@highest_precision
def support_visibility(points, valid, T_cw, K, width: int, height: int, occluders, occluder_valid,
                       cfg: ViewPlanConfig = ViewPlanConfig()) -> jax.Array:
    """(N,) bool: which support points one camera sees (module docstring, step 3).

    Args:
      points: (N, 3) world support points; valid: (N,) bool.
      T_cw: (4, 4) OpenCV world-to-camera; K: (3, 3) intrinsics of a width x height image (px).
      occluders: (M, 3) world points; occluder_valid: (M,) bool.
      cfg: near, depth_tol, depth_rel_tol, zbuffer_width.
    vmap over T_cw (and K) for many cameras; jit-friendly (width, height and cfg static).
    """
    gh, gw = zbuffer_shape(width, height, cfg.zbuffer_width)

    def cells(P):
        uv, z = V.project(P, K, T_cw)
        inside = (z > cfg.near) & (uv[:, 0] >= 0) & (uv[:, 0] < width) & (uv[:, 1] >= 0) & (uv[:, 1] < height)
        cu = jnp.clip(jnp.floor(uv[:, 0] * gw / width), 0, gw - 1).astype(jnp.int32)
        cv = jnp.clip(jnp.floor(uv[:, 1] * gh / height), 0, gh - 1).astype(jnp.int32)
        return cv * gw + cu, z, inside

    oc, oz, oin = cells(jnp.asarray(occluders, F32))
    oin = oin & occluder_valid
    zbuf = jnp.full(gh * gw + 1, jnp.inf, F32).at[jnp.where(oin, oc, gh * gw)].min(oz)
    sc, sz, sin = cells(jnp.asarray(points, F32))
    return sin & valid & (sz <= zbuf[sc] + cfg.depth_tol + cfg.depth_rel_tol * sz)


@functools.partial(jax.jit, static_argnames=("width", "height", "cfg"))
def candidate_visibility(support: CoarseSupport, T_cw, K, width: int, height: int,
                         cfg: ViewPlanConfig = ViewPlanConfig()) -> jax.Array:
    """(C, N_s) bool :func:`support_visibility` of every candidate T_cw (C, 4, 4), one K (3, 3)."""
    return jax.vmap(lambda T: support_visibility(support.points, support.valid, T, K, width, height,
                                                 support.occluders, support.occluder_valid, cfg))(T_cw)


# ----------------------------------------------------------------------------- greedy selection


@struct.dataclass
class Selection:
    """Greedy choice of K views. index: (K,) int32 candidate index (-1: none left); ok: (K,) bool;
    score: (K,) J of the chosen view; terms: (K, 3) normalized [C_sem, C_par, C_move]; terms_raw:
    (K, 3) the same before normalization (fractions, fractions, rad)."""

    index: jax.Array
    ok: jax.Array
    score: jax.Array
    terms: jax.Array
    terms_raw: jax.Array


def normalize_term(x: jax.Array, mask: jax.Array, mode: str = "max") -> jax.Array:
    """(C,) term x >= 0 scaled to [0, 1] over the candidates in ``mask`` (0 outside it).

    "max": x / max_mask(x) (keeps ratios: 0.8 vs 1.0 coverage stays 0.8 vs 1.0); "minmax":
    (x - min) / (max - min) (stretches the spread of the available candidates to [0, 1]). A term
    that is 0 (max) or constant (minmax) over the mask gives 0 everywhere.
    """
    hi = jnp.max(jnp.where(mask, x, -jnp.inf))
    lo = jnp.min(jnp.where(mask, x, jnp.inf)) if mode == "minmax" else jnp.zeros((), x.dtype)
    if mode not in ("max", "minmax"):
        raise ValueError(f"normalization: expected 'max' or 'minmax', got {mode!r}")
    span = hi - lo
    return jnp.where(mask & (span > 1e-9), (x - lo) / jnp.where(span > 1e-9, span, 1.0), 0.0)


def _unit(x):
    return x / jnp.maximum(jnp.linalg.norm(x, axis=-1, keepdims=True), 1e-9)


@functools.partial(jax.jit, static_argnames=("cfg",))
@highest_precision
def greedy_select(visible, valid, centers, q, feasible, q_current, first_center, centroid,
                  cfg: ViewPlanConfig = ViewPlanConfig()) -> Selection:
    """K greedy argmax steps of J (module docstring, step 4).

    Args:
      visible: (C, N) bool support visibility per candidate; valid: (N,) bool support points.
      centers: (C, 3) candidate camera centres, m; q: (C, 6) their joints, rad; feasible: (C,).
      q_current: (6,) joints at the first view; first_center: (3,) first camera centre;
      centroid: (3,) support centroid (world, m).
    Returns:
      :class:`Selection` with K = cfg.num_views.
    """
    vis = visible & valid[None, :]
    n_valid = jnp.maximum(jnp.sum(valid), 1).astype(F32)
    c_sem = jnp.sum(vis, axis=1) / n_valid
    dirs = _unit(centers - centroid)
    w = cfg.par_direction_weight

    def step(carry, _):
        chosen, covered, maxcos, q_prev = carry
        avail = feasible & ~chosen
        good = avail & (c_sem >= cfg.min_sem_coverage)
        elig = jnp.where(jnp.any(good), good, avail)
        new = jnp.sum(vis & ~covered[None, :], axis=1) / n_valid
        c_par = w * jnp.arccos(jnp.clip(maxcos, -1.0, 1.0)) / jnp.pi + (1.0 - w) * new
        c_move = jnp.linalg.norm(q - q_prev, axis=1)
        raw = jnp.stack([c_sem, c_par, c_move], axis=1)
        norm = jnp.stack([normalize_term(t, elig, cfg.normalization) for t in (c_sem, c_par, c_move)], axis=1)
        J = cfg.lambda_cov * norm[:, 0] + cfg.lambda_par * norm[:, 1] - cfg.lambda_move * norm[:, 2]
        k = jnp.argmax(jnp.where(elig, J, -jnp.inf))
        ok = jnp.any(elig)
        chosen = chosen.at[k].set(chosen[k] | ok)
        covered = jnp.where(ok, covered | vis[k], covered)
        maxcos = jnp.where(ok, jnp.maximum(maxcos, dirs @ dirs[k]), maxcos)
        q_prev = jnp.where(ok, q[k], q_prev)
        out = (jnp.where(ok, k, -1).astype(jnp.int32), ok, jnp.where(ok, J[k], 0.0), norm[k], raw[k])
        return (chosen, covered, maxcos, q_prev), out

    C, N = visible.shape
    maxcos0 = dirs @ _unit(first_center - centroid)
    init = (jnp.zeros(C, bool), jnp.zeros(N, bool), maxcos0, jnp.asarray(q_current, F32))
    _, (idx, ok, score, terms, raw) = jax.lax.scan(step, init, None, length=cfg.num_views)
    return Selection(index=idx, ok=ok, score=score, terms=terms, terms_raw=raw)


# ----------------------------------------------------------------------------- the plan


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
    if cfg.min_height_above_top is not None and not bool(sup.empty):
        # views from at or below the support's top see a container's near wall only (config)
        top = float(np.max(np.asarray(sup.points)[np.asarray(sup.valid), 2]))
        high = np.asarray(ik.feasible) & (np.asarray(T_wc[:, 2, 3]) >= top + cfg.min_height_above_top)
        if high.any():
            ik = ik.replace(feasible=jnp.asarray(high))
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
