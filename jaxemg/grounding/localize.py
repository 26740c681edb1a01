"""Language-conditioned 3D localization of a target on a Semantic-3DGS (paper, "Open-Vocabulary
3D Localization"), pure JAX, jitted, static shapes; vmap over queries or scenes.

Steps of :func:`localize` (thresholds: :class:`GroundingConfig`; world frame, metres):

1. relevance s_k (:mod:`jaxemg.grounding.relevance`), 0 for invalid Gaussians;
2. support K = {k : valid_k and s_k > delta};
3. robust step (``outlier_radius`` not None): drop support Gaussians farther than
   outlier_radius from the coordinate-wise alpha-weighted median of the support (stray
   Gaussians far from the object cannot drag the centroid). The median weighs by opacity, not
   by w_k: a few tiny opaque strays have huge alpha / trace(Sigma) and would own a w-weighted
   median (tests/test_grounding_localize.py, test_robust_step_drops_stray_gaussians);
4. weights w_k = alpha_k / (trace(Sigma_k) + trace_eps), centroid sum_K w mu / sum_K w (the
   paper's estimator); rotation and principal stds by weighted PCA of the support means with
   the same weights (:func:`jaxemg.grounding.pose.pca_frame`, its sign convention); extent =
   max - min of the support means along each principal axis (full side lengths of the oriented
   box of the centres, m; it excludes the Gaussians' own spread); the position is that box's
   centre (the default) or the centroid (``cfg.experimental.position="mean"``; see the
   config); given the fitted views' camera centres, it then moves away from the cameras by the
   depth the one-sided support misses (symmetric completion, :func:`completion_shift`),
   except for a support the planar check (6) rejects (a picture has no hidden depth);
5. "not found" if |K| < min_support_count or sum_K alpha < min_support_mass;
6. planar check (:mod:`jaxemg.grounding.planar`; its PCA weighs by ``cfg.planar.weights``,
   opacity by default) -> "rejected: planar";
7. confidence = mean_K(s_k) * (1 - exp(-sum_K(alpha_k) / mass_scale)) in [0, 1): how clearly
   the support matches the phrase times how much opaque evidence supports it; 0 unless found.

Status precedence: not found (1) before rejected (2) before found (0). A not-found result has
position 0 and identity rotation; a rejected one keeps the distractor's position and pose.
"""
from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxemg.grounding.components import component_keep, grow_connected
from jaxemg.grounding.config import GroundingConfig
from jaxemg.grounding.planar import PLANAR_REASONS, PlanarCheck, planar_check
from jaxemg.grounding.pose import icp, pca_frame, weighted_quantile  # noqa: F401 (re-exported)
from jaxemg.grounding.relevance import relevance
from jaxemg.precision import highest_precision
from jaxemg.splat.gaussians import Gaussians

FOUND, NOT_FOUND, REJECTED_PLANAR = 0, 1, 2
STATUS_NAMES = ("found", "not found", "rejected: planar")
"""Status code -> name."""
REASONS = (
    "found",
    "too few support Gaussians (count < min_support_count)",
    "too little support opacity mass (sum alpha < min_support_mass)",
    "support is a planar display distractor",
)
"""Reason code -> text (index = GroundingResult.reason)."""


@struct.dataclass
class GroundingResult:
    """One localization (add leading axes under vmap).

    position: (3,) world, m (weighted centroid of the support); rotation: (3, 3) object axes
    (columns, decreasing variance, det +1) in world; extent: (3,) full side lengths of the
    support centres along the axes, m; std: (3,) principal standard deviations, m; support:
    (N,) bool final support mask; relevance: (N,) s_k; confidence: () in [0, 1); status: ()
    int32 (FOUND / NOT_FOUND / REJECTED_PLANAR); reason: () int32 index into REASONS;
    support_count: () int32; support_mass: () sum of alpha over the support; planar:
    PlanarCheck diagnostics.
    """
    position: jax.Array
    rotation: jax.Array
    extent: jax.Array
    std: jax.Array
    support: jax.Array
    relevance: jax.Array
    confidence: jax.Array
    status: jax.Array
    reason: jax.Array
    support_count: jax.Array
    support_mass: jax.Array
    planar: PlanarCheck


def gaussian_weights(g: Gaussians, trace_eps: float = 1e-8) -> jax.Array:
    """(N,) w_k = alpha_k / (trace(Sigma_k) + trace_eps), 1/m^2 (trace(Sigma) = sum of the
    squared scales, independent of the rotation); 0 for invalid rows."""
    tr = jnp.sum(jnp.exp(2.0 * g.log_scales), axis=-1) + trace_eps
    return jnp.where(g.valid, g.opacity() / tr, 0.0)


def weighted_median(x: jax.Array, w: jax.Array) -> jax.Array:
    """() lower weighted median of x (N,) with weights w (N,) >= 0 (:func:`weighted_quantile`, 0.5)."""
    return weighted_quantile(x, w, 0.5)


@highest_precision
def completion_shift(means: jax.Array, support: jax.Array, centre: jax.Array, cameras: jax.Array) -> jax.Array:
    """Symmetric amodal completion of a support seen from one side (applied whenever camera centres are given).

    Wrist views all come from the robot side, so the support covers an object's near surface
    only and its box centre lies in front of the true centre (a sphere of radius r seen from the
    front: the visible cap spans r in depth, its centre is r/2 short). Assuming the hidden depth
    of the object equals its smaller visible cross extent, the centre moves away from the
    cameras by max(0, min(e_v, e_z) - e_u) / 2, where u = horizontal direction from the mean
    camera centre to ``centre``, v = z x u, and e_* = extents of the support means along u, v
    and world z. A support seen from around (e_u already full) or a flat lying object (e_z small)
    does not move.

    Args:
      means: (N, 3) Gaussian centres, world, m; support: (N,) bool; centre: (3,) current estimate;
      cameras: (V, 3) camera centres of the fitted views, world, m.
    Returns:
      (3,) shift to add to ``centre``, m (zero when the horizontal direction is undefined).
    """
    d = centre - jnp.mean(cameras, axis=0)
    d = d.at[2].set(0.0)
    n = jnp.linalg.norm(d)
    u = d / jnp.maximum(n, 1e-9)
    v = jnp.array([-u[1], u[0], 0.0], u.dtype)

    def extent(x):
        return (jnp.max(jnp.where(support, x, -jnp.inf)) - jnp.min(jnp.where(support, x, jnp.inf)))

    any_support = jnp.any(support)
    e_u, e_v, e_z = extent(means @ u), extent(means @ v), extent(means[:, 2])
    shift = 0.5 * jnp.maximum(0.0, jnp.minimum(e_v, e_z) - e_u)
    return jnp.where(any_support & (n > 1e-3), shift, 0.0) * u


@highest_precision
def localize_from_relevance(g: Gaussians, s: jax.Array, cfg: GroundingConfig = GroundingConfig(),
                            cameras: jax.Array | None = None) -> GroundingResult:
    """Steps 2-7 of the module docstring for given relevance s (N,) (not jitted by itself);
    ``cameras`` (V, 3) world camera centres enable the symmetric completion (:func:`completion_shift`)."""
    w_all = gaussian_weights(g, cfg.trace_eps)
    support = g.valid & (s > cfg.delta)
    if cfg.outlier_radius is not None:
        w0 = jnp.where(support, g.opacity(), 0.0)     # votes by alpha, not alpha / trace (below)
        centre = jax.vmap(weighted_median, in_axes=(1, None))(g.means, w0)
        support = support & (jnp.linalg.norm(g.means - centre, axis=-1) <= cfg.outlier_radius)
    if cfg.component_link is not None:
        support = component_keep(g.means, g.opacity(), support, cfg.component_link, cfg.component_min_fraction,
                                 cfg.component_capacity).keep
    w = jnp.where(support, w_all, 0.0)
    c, R, std = pca_frame(g.means, w, cfg.skew_eps)
    proj = (g.means - c) @ R
    hi = jnp.max(jnp.where(support[:, None], proj, -jnp.inf), axis=0)
    lo = jnp.min(jnp.where(support[:, None], proj, jnp.inf), axis=0)
    count = jnp.sum(support.astype(jnp.int32))
    alpha = g.opacity()
    mass = jnp.sum(jnp.where(support, alpha, 0.0))
    any_support = count > 0
    extent = jnp.where(any_support, hi - lo, 0.0)
    if cfg.experimental.position == "box":
        c = c + R @ jnp.where(any_support, 0.5 * (hi + lo), 0.0)
    planar = planar_check(g.means, alpha, g.valid, support, alpha if cfg.planar.weights == "alpha" else w_all,
                          cfg.planar, cfg.experimental.require_panel)
    if cameras is not None:
        c = c + completion_shift(g.means, support, c, jnp.asarray(cameras, c.dtype))
    # A support rejected as a flat display has no hidden depth and is reported where its picture
    # is: the trimmed plane's centre, never completed (completing moved rejected pictures 4-5 cm
    # behind their display; the box of the whole support reached 4-5 cm in front of two fitted
    # displays, over table strays).
    c = jnp.where(planar.reject, planar.centre, c)
    few, light = count < cfg.min_support_count, mass < cfg.min_support_mass
    reason = jnp.where(few, 1, jnp.where(light, 2, jnp.where(planar.reject, 3, 0))).astype(jnp.int32)
    status = jnp.where(reason == 0, FOUND, jnp.where(reason == 3, REJECTED_PLANAR, NOT_FOUND)).astype(jnp.int32)
    mean_s = jnp.sum(jnp.where(support, s, 0.0)) / jnp.maximum(count, 1)
    confidence = jnp.where(status == FOUND, mean_s * (1.0 - jnp.exp(-mass / cfg.mass_scale)), 0.0)
    not_found = status == NOT_FOUND
    return GroundingResult(
        position=jnp.where(not_found, 0.0, c),
        rotation=jnp.where(not_found, jnp.eye(3, dtype=R.dtype), R),
        extent=jnp.where(not_found, 0.0, extent), std=jnp.where(not_found, 0.0, std),
        support=support, relevance=s, confidence=confidence, status=status, reason=reason,
        support_count=count, support_mass=mass, planar=planar)


@functools.partial(jax.jit, static_argnames=("cfg",))
def localize(g: Gaussians, f_clip: jax.Array, e_pos: jax.Array, e_neg: jax.Array,
             cfg: GroundingConfig = GroundingConfig(), cameras: jax.Array | None = None) -> GroundingResult:
    """Localize the phrase with embedding ``e_pos`` in the Gaussians (module docstring).

    Args:
      g: Gaussians (N rows, world frame); f_clip: (N, D) per-Gaussian CLIP-space vectors
        (e.g. ``decode_gaussians(params, g)[0]``); e_pos: (D,) target phrase embedding; e_neg:
        (M, D) negative phrase embeddings (``cfg.negatives`` through the same encoder);
      cfg: static GroundingConfig; cameras: (V, 3) world centres of the cameras the Gaussians
        were fitted from (enables the symmetric completion; None = no completion).
    Batch over queries with ``jax.vmap(localize, in_axes=(None, None, 0, None))`` or over
    scenes (same N) with ``in_axes=(0, 0, None, None)``.
    """
    s = relevance(f_clip, e_pos, e_neg, g.valid, cfg.tau, cfg.relevance_mode)
    return localize_from_relevance(g, s, cfg, cameras)


def _cluster(g: Gaussians, remaining: jax.Array, radius: float, steps: int = 3) -> jax.Array:
    """(N,) bool: the Gaussians of ``remaining`` within ``radius`` of a centre found by starting
    at the opacity-weighted coordinate median of ``remaining`` and ``steps`` mean-shift steps
    (opacity-weighted mean of the members)."""
    a = jnp.where(remaining, g.opacity(), 0.0)
    centre = jax.vmap(weighted_median, in_axes=(1, None))(g.means, a)
    for _ in range(steps):
        members = remaining & (jnp.linalg.norm(g.means - centre, axis=-1) <= radius)
        wa = jnp.where(members, a, 0.0)
        centre = jnp.where(jnp.sum(wa) > 0, jnp.sum(wa[:, None] * g.means, 0) / jnp.maximum(jnp.sum(wa), 1e-12),
                           centre)
    return remaining & (jnp.linalg.norm(g.means - centre, axis=-1) <= radius)


def _split_parts(members: jax.Array, lab: jax.Array, part_mass: jax.Array, min_mass: float
                 ) -> tuple[jax.Array, jax.Array]:
    """The heaviest connected part of a grown candidate and whether another is worth a split.

    Args:
      members: (N,) bool grown candidate; lab, part_mass: as returned with it by
        :func:`grow_connected`; min_mass: a split needs a second part of at least this opacity
        mass.
    Returns:
      (heaviest (N,) bool: the Gaussians of the part of largest opacity mass, split () bool: the
      second heaviest part's mass >= min_mass)."""
    top2, idx = jax.lax.top_k(part_mass, 2)
    return members & (lab == idx[0]), top2[1] >= min_mass


@highest_precision
def behind_partner(cands: GroundingResult, alpha: jax.Array, means: jax.Array, camera: jax.Array,
                   min_gap: float, max_gap: float, margin: float, top_band: float) -> jax.Array:
    """(C,) int32: for each candidate rejected as planar, the found or rejected candidate
    standing behind its plane (the heaviest if several), else -1 (:func:`merge_behind`).

    Candidate j stands behind rejected candidate i when the opacity-weighted mean of j's support
    centres lies min_gap..max_gap (m) behind i's plane, seen from ``camera`` (3,) (the mean
    camera centre, world, m), within i's in-plane radius + ``margin`` of i's plane centre, and
    j lies in the band seen over i's top edge: the opacity-weighted 2 % height quantile of j is
    at least i's 98 % quantile - ``top_band`` (a far wall seen over a near wall shows its top
    only; what lies behind a display on the table, or stands lower, does not qualify).

    Args:
      cands: GroundingResult with a leading (C,) axis; alpha: (N,) opacity; means: (N, 3) world, m.
    """
    C = cands.status.shape[0]
    a = jnp.where(cands.support, alpha[None, :], 0.0)                        # (C, N)
    mass = cands.support_mass                                                # (C,) = a.sum(1)
    centre_j = (a @ means) / jnp.maximum(mass, 1e-12)[:, None]               # (C, 3)
    c_i, n_i = cands.planar.centre, cands.planar.normal                      # (C, 3)
    n_i = n_i * jnp.where(jnp.sum(n_i * (c_i - camera), axis=1) < 0, -1.0, 1.0)[:, None]  # away from camera
    d = centre_j[None, :, :] - c_i[:, None, :]                               # (i, j, 3)
    depth = jnp.sum(d * n_i[:, None, :], axis=-1)
    lateral = jnp.linalg.norm(d - depth[..., None] * n_i[:, None, :], axis=-1)
    partner_ok = (cands.status == FOUND) | (cands.status == REJECTED_PLANAR)
    z = means[:, 2]
    z_lo = jax.vmap(lambda w: weighted_quantile(z, w, 0.02))(a)              # (C,)
    z_hi = jax.vmap(lambda w: weighted_quantile(z, w, 0.98))(a)
    ok = ((cands.status == REJECTED_PLANAR)[:, None] & partner_ok[None, :]
          & ~jnp.eye(C, dtype=bool) & (depth >= min_gap) & (depth <= max_gap)
          & (lateral <= cands.planar.radius[:, None] + margin)
          & (z_lo[None, :] >= z_hi[:, None] - top_band))
    best = jnp.argmax(jnp.where(ok, mass[None, :], -1.0), axis=1)
    return jnp.where(jnp.any(ok, axis=1), best, -1).astype(jnp.int32)


@highest_precision
def merge_behind(g: Gaussians, s: jax.Array, cands: GroundingResult, cameras: jax.Array,
                 cfg: GroundingConfig) -> tuple[GroundingResult, jax.Array]:
    """Join a container's near wall, rejected as a flat display, with its far wall behind it.

    Few low views of an open basket see its near wall (flat, upright: it passes the planar
    check) and, over the rim, a part of its far wall, 10-30 cm behind it, as a separate
    candidate; the far-wall scrap was then reported ~7 cm from the basket's centre. A picture
    on a display has nothing of the phrase behind it inside its outline (the photo setting's
    real target stands in front of or beside the display). So a rejected candidate i with a
    found or rejected candidate j behind it (:func:`behind_partner`, ``cfg.merge_min_gap`` ..
    ``cfg.merge_max_gap`` behind i's plane, inside its outline + ``cfg.merge_margin``, in the
    band seen over i's top edge (``cfg.merge_top_band``); two parallel flat walls are a box too)
    is localized again on the union of both supports, without the component filter and the
    planar check (the near wall holds most of the mass, so
    the union is as flat as it; both parts are connected candidates already). If the union is
    found (enough support), it replaces i, its planar diagnostics are i's with reason 5
    ("a container's near wall"), and j is marked absorbed (it cannot be chosen).

    Args:
      g: Gaussians; s: (N,) relevance; cands: (C,) candidates of :func:`localize_candidates`;
      cameras: (V, 3) fitted camera centres, world, m; cfg: the candidates' config.
    Returns:
      (candidates with the merged results in place of the rejected ones, absorbed (C,) bool).
    """
    C = cands.status.shape[0]
    # both parts are connected candidates already, and the near wall alone is flat: the union is
    # localized without the component filter (it would drop a far-wall scrap of 2 % of the mass)
    # and without the planar check (the near wall holds most of the mass, so the union is flat too)
    merged_cfg = dataclasses.replace(cfg, component_link=None, outlier_radius=None,
                                     planar=dataclasses.replace(cfg.planar, enabled=False))
    partner = behind_partner(cands, g.opacity(), g.means, jnp.mean(cameras, axis=0),
                             cfg.merge_min_gap, cfg.merge_max_gap, cfg.merge_margin, cfg.merge_top_band)

    def one(absorbed, i):
        j = partner[i]
        cand_i = jax.tree_util.tree_map(lambda x: x[i], cands)

        def merge(_):
            union = cands.support[i] | cands.support[jnp.maximum(j, 0)]
            res = localize_from_relevance(g, jnp.where(union, s, 0.0), merged_cfg, cameras)
            res = res.replace(planar=cand_i.planar.replace(reject=jnp.zeros((), bool), reason=jnp.asarray(5, jnp.int32)))
            take = res.status == FOUND
            out = jax.tree_util.tree_map(lambda m, o: jnp.where(take, m, o), res, cand_i)
            return out, take

        out, take = jax.lax.cond(j >= 0, merge, lambda _: (cand_i, jnp.zeros((), bool)), None)
        absorbed = absorbed.at[jnp.maximum(j, 0)].set(absorbed[jnp.maximum(j, 0)] | take)
        return absorbed, out

    absorbed, merged = jax.lax.scan(one, jnp.zeros((C,), bool), jnp.arange(C))
    return merged, absorbed


@functools.partial(jax.jit, static_argnames=("cfg",))
def localize_candidates(g: Gaussians, f_clip: jax.Array, e_pos: jax.Array, e_neg: jax.Array,
                        cfg: GroundingConfig = GroundingConfig(), cameras: jax.Array | None = None
                        ) -> tuple[GroundingResult, GroundingResult]:
    """Localization that survives several matching objects (a real banana and a photo of one).

    The support {valid, s_k > delta} is split greedily into ``cfg.num_candidates`` spatial
    clusters (:func:`_cluster`, radius ``cfg.cluster_radius``, grown by the support Gaussians
    connected to it at ``cfg.cluster_link``: :func:`grow_connected`; each taken out of the rest);
    every cluster is localized on its own (:func:`localize_from_relevance` with s masked to the
    cluster: robust step (skipped for grown clusters, which are connected already), component
    filter, not-found and planar checks, confidence). The chosen result is the found
    candidate with the most evidence (sum of s_k alpha_k over its support; the confidence
    saturates, so it cannot rank two large candidates); if none is found, the first rejected one (the
    display that fooled the phrase) or else the first candidate (not found).

    Returns:
      (chosen GroundingResult, candidates GroundingResult with a leading (C,) axis, in cluster
      order). Arguments as :func:`localize`.

    A candidate rejected as planar that holds two or more connected parts (``cluster_link``)
    of opacity mass >= ``cfg.split_mass`` is cut to its heaviest part and localized again
    (``cfg.split_rejected``); the other parts go back to the rest for the next candidates. A
    display and the real object beside it in one ball (a bottle 4 cm from its photo, both in the
    display's plane) otherwise make one flat candidate that is rejected with the object in it.

    With ``cfg.merge_behind`` and ``cameras`` given, a rejected candidate with a found or
    rejected candidate behind its plane is localized again on both (:func:`merge_behind`: a basket's near and far
    walls); the absorbed candidate cannot be chosen.
    """
    s = relevance(f_clip, e_pos, e_neg, g.valid, cfg.tau, cfg.relevance_mode)
    # A grown candidate is one connected object already; the robust step's ball around its
    # median would cut the corners off a large one (a 34 cm basket's are 21 cm from its centre).
    cand_cfg = cfg if cfg.cluster_link is None else dataclasses.replace(cfg, outlier_radius=None)

    def step(remaining, _):
        members = _cluster(g, remaining, cfg.cluster_radius)
        if cfg.cluster_link is None:
            return remaining & ~members, localize_from_relevance(g, jnp.where(members, s, 0.0), cand_cfg, cameras)
        members, lab, part_mass = grow_connected(g, remaining, members, cfg.cluster_link, cfg.component_capacity)
        res = localize_from_relevance(g, jnp.where(members, s, 0.0), cand_cfg, cameras)
        if cfg.split_rejected:
            part, several = _split_parts(members, lab, part_mass, cfg.split_mass)

            def split(_):
                return part, localize_from_relevance(g, jnp.where(part, s, 0.0), cand_cfg, cameras)

            members, res = jax.lax.cond((res.status == REJECTED_PLANAR) & several, split,
                                        lambda _: (members, res), None)
        return remaining & ~members, res

    base = g.valid & (s > cfg.delta)
    _, cands = jax.lax.scan(step, base, None, length=cfg.num_candidates)
    absorbed = jnp.zeros((cfg.num_candidates,), bool)
    if cfg.merge_behind and cameras is not None:
        cands, absorbed = merge_behind(g, s, cands, jnp.asarray(cameras, g.means.dtype), cand_cfg)
    found = (cands.status == FOUND) & ~absorbed
    rejected = (cands.status == REJECTED_PLANAR) & ~absorbed
    # relevance-weighted opacity mass of each candidate's support (not the confidence, which saturates)
    value = jnp.sum(jnp.where(cands.support, (s * g.opacity())[None, :], 0.0), axis=1)
    score = jnp.where(found, value, -1.0)
    pick = jnp.where(jnp.any(found), jnp.argmax(score),
                     jnp.where(jnp.any(rejected), jnp.argmax(rejected), 0))
    chosen = jax.tree_util.tree_map(lambda x: x[pick], cands)
    return chosen.replace(relevance=s), cands


@functools.partial(jax.jit, static_argnames=("cfg",))
def refine_pose(g: Gaussians, result: GroundingResult, template: jax.Array,
                cfg: GroundingConfig = GroundingConfig()) -> tuple[jax.Array, jax.Array, jax.Array]:
    """ICP refinement of ``result``'s pose to a template point cloud.

    Uses the min(icp_capacity, N) support Gaussians of largest w_k (brute-force matching), and
    starts from (result.rotation, result.position): give the template in its own PCA frame
    (:func:`jaxemg.grounding.pose.canonicalize_template`) so that start is consistent.

    Args:
      template: (M, 3) object-frame points, m.
    Returns:
      R (3, 3), t (3,) object-to-world pose, rmse () m.
    """
    w = jnp.where(result.support, gaussian_weights(g, cfg.trace_eps), 0.0)
    k = min(cfg.icp_capacity, g.num)
    _, idx = jax.lax.top_k(jnp.where(result.support, w, -1.0), k)
    return icp(g.means[idx], w[idx], template, result.rotation, result.position,
               cfg.icp_iterations, cfg.icp_max_distance)


def status_name(code) -> str:
    """Name of a status code (0 found, 1 not found, 2 rejected: planar)."""
    return STATUS_NAMES[int(code)]


def describe(result: GroundingResult) -> str:
    """One-line human-readable summary of an unbatched result (host side)."""
    st, rs = int(result.status), int(result.reason)
    p = np.asarray(result.position)
    text = (f"{STATUS_NAMES[st]}: {REASONS[rs]}; position [{p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}] m, "
            f"confidence {float(result.confidence):.2f}, support {int(result.support_count)} "
            f"(mass {float(result.support_mass):.1f})")
    if st != NOT_FOUND:
        text += f"; planar check: {PLANAR_REASONS[int(result.planar.reason)]}"
    return text
