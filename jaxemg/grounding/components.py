"""Spatial connected components of a localization support (pure JAX, static shapes).

Why: in clutter a few Gaussians of an occluder right in front of the target (a mug's rim seen
against a plush toy) take the target's features, and the support's box stretches over them
(measured 6 cm of error on a 10 cm deep toy). Those strays are joined to the target by no chain
of nearby Gaussians, while every part of a real object is (an object cut in two by an occluder
leaves two large parts, both kept).

Algorithm (:func:`component_keep`):

1. the graph's nodes (fixed K = ``capacity``, the rest join later): first the most opaque
   support Gaussian of every occupied voxel (cubes of side ``voxel``, default link / 2, from
   the support's minimum corner), then the most opaque remaining ones; edges link nodes closer
   than ``link`` (m). Covering the voxels first keeps chains through every region of a large
   support: with the K most opaque alone, a 34 cm basket's 1,500 support Gaussians at
   128 x 96 lost the nodes of its floor and fell apart into wall parts (a K of 1024);
2. labels = the smallest node index reachable (min-label propagation with pointer jumping in a
   ``lax.while_loop``, at most ``max_iters`` rounds; converged when no label changes);
3. every support Gaussian takes the label of its nearest node if that node is within ``link``
   (nodes take their own); others get no label and are dropped;
4. component mass = sum of alpha over its Gaussians; a component is kept when its mass is at
   least ``min_fraction`` of the heaviest one's.

``component_keep_reference`` is the same with a Python BFS, for tests. :func:`grow_connected`
grows a set of Gaussians by the components (of another set) that it touches (the clustering
of :func:`jaxemg.grounding.localize.localize_candidates`).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxemg.splat.gaussians import Gaussians


@struct.dataclass
class Components:
    """keep: (N,) bool support Gaussians kept; label: (N,) int32 component (node index of its
    smallest member, -1 = none); mass: (K,) alpha mass per label; num_components: () int32
    components with mass > 0; dropped_mass: () alpha mass removed; converged: () bool (the
    propagation ended before max_iters); overflow: () bool (support larger than capacity: the
    rest joined through their nearest node); voxel_overflow: () bool (more occupied voxels
    than capacity: some regions have no node, and chains through them can break)."""

    keep: jax.Array
    label: jax.Array
    mass: jax.Array
    num_components: jax.Array
    dropped_mass: jax.Array
    converged: jax.Array
    overflow: jax.Array
    voxel_overflow: jax.Array


VOXEL_BITS = 10
"""Voxel coordinates per axis are clipped to [0, 2^10): a support wider than 1024 voxels
(15 m at 1.5 cm) shares its far voxels (fewer covered nodes there, nothing wrong)."""


def voxel_first(means: jax.Array, alpha: jax.Array, support: jax.Array, voxel: float) -> jax.Array:
    """(N,) bool: the most opaque support Gaussian of each occupied voxel (ties: lowest index).

    Voxels are cubes of side ``voxel`` (m) from the support's coordinate-wise minimum."""
    N = means.shape[0]
    lo = jnp.min(jnp.where(support[:, None], means, jnp.inf), axis=0)
    lo = jnp.where(jnp.isfinite(lo), lo, 0.0)
    q = jnp.clip(jnp.floor((means - lo) / jnp.asarray(voxel, means.dtype)), 0, 2 ** VOXEL_BITS - 1).astype(jnp.int32)
    key = (q[:, 0] << (2 * VOXEL_BITS)) | (q[:, 1] << VOXEL_BITS) | q[:, 2]
    key = jnp.where(support, key, jnp.int32(2 ** (3 * VOXEL_BITS)))
    idx = jnp.arange(N, dtype=jnp.int32)
    order = jnp.lexsort((idx, -alpha, key))
    ks = key[order]
    first = jnp.concatenate([jnp.ones((1,), bool), ks[1:] != ks[:-1]]) & support[order]
    return jnp.zeros((N,), bool).at[order].set(first)


def component_keep(means: jax.Array, alpha: jax.Array, support: jax.Array, link: float,
                   min_fraction: float, capacity: int = 1024, max_iters: int = 64,
                   chunk: int = 4096, voxel: float | None = None) -> Components:
    """Connected components of the support (module docstring).

    Args:
      means: (N, 3) world, m; alpha: (N,) opacity in [0, 1]; support: (N,) bool;
      link: edge length, m; min_fraction: keep components with mass >= this x the largest;
      capacity: K graph nodes (static); max_iters: propagation rounds (static);
      chunk: rows per block when assigning non-node Gaussians to nodes (memory N x K / blocks);
      voxel: node-coverage voxel side, m (None = link / 2).
    Returns:
      :class:`Components`.
    """
    N = means.shape[0]
    K = min(int(capacity), N)
    first = voxel_first(means, alpha, support, link / 2 if voxel is None else voxel)
    # one node per occupied voxel first, then the rest of the support, most opaque first
    score = jnp.where(support, alpha + jnp.where(first, 2.0, 1.0), 0.0)
    _, idx = jax.lax.top_k(score, K)
    node_ok = support[idx]
    P = means[idx]
    d2 = jnp.sum((P[:, None, :] - P[None, :, :]) ** 2, axis=-1)
    adj = (d2 <= link * link) & node_ok[:, None] & node_ok[None, :]
    big = jnp.int32(K)
    lab0 = jnp.where(node_ok, jnp.arange(K, dtype=jnp.int32), big)

    def cond(c):
        lab, changed, it = c
        return changed & (it < max_iters)

    def body(c):
        lab, _, it = c
        new = jnp.minimum(lab, jnp.min(jnp.where(adj, lab[None, :], big), axis=1))
        new = jnp.where(new < big, new[jnp.minimum(new, big - 1)], big)   # pointer jumping
        new = jnp.minimum(new, lab)
        return new, jnp.any(new != lab), it + 1

    lab, changed, _ = jax.lax.while_loop(cond, body, (lab0, jnp.array(True), jnp.int32(0)))

    # every Gaussian -> its nearest node (within link), in row blocks
    pad = (-N) % chunk if N > chunk else 0
    Mp = jnp.concatenate([means, jnp.zeros((pad, 3), means.dtype)]) if pad else means
    blocks = Mp.reshape(-1, min(chunk, N), 3)

    def nearest(rows):
        dd = jnp.sum((rows[:, None, :] - P[None, :, :]) ** 2, axis=-1)
        dd = jnp.where(node_ok[None, :], dd, jnp.inf)
        j = jnp.argmin(dd, axis=1)
        return j, jnp.take_along_axis(dd, j[:, None], axis=1)[:, 0]

    j, dmin = jax.lax.map(nearest, blocks)
    j, dmin = j.reshape(-1)[:N], dmin.reshape(-1)[:N]
    label = jnp.where(support & (dmin <= link * link), lab[j], big)
    label = label.at[idx].set(jnp.where(node_ok, lab, label[idx]))  # nodes keep their own label
    has = support & (label < big)
    mass = jax.ops.segment_sum(jnp.where(has, alpha, 0.0), jnp.where(has, label, 0), num_segments=K)
    keep = has & (mass[jnp.where(has, label, 0)] >= min_fraction * jnp.max(mass))
    return Components(keep=keep, label=jnp.where(has, label, -1).astype(jnp.int32), mass=mass,
                      num_components=jnp.sum(mass > 0).astype(jnp.int32),
                      dropped_mass=jnp.sum(jnp.where(support & ~keep, alpha, 0.0)),
                      converged=~changed, overflow=jnp.sum(support) > K, voxel_overflow=jnp.sum(first) > K)


def _voxel_first_reference(means32, alpha32, support, voxel) -> np.ndarray:
    """:func:`voxel_first` with a Python dict (float32 voxel coordinates, as the JAX path)."""
    lo = means32[support].min(0) if support.any() else np.zeros(3, np.float32)
    q = np.clip(np.floor((means32 - lo) / np.float32(voxel)), 0, 2 ** VOXEL_BITS - 1).astype(np.int64)
    best = {}
    for k in np.flatnonzero(support):
        v = tuple(q[k])
        if v not in best or alpha32[k] > alpha32[best[v]]:
            best[v] = k
    out = np.zeros(len(means32), bool)
    out[list(best.values())] = True
    return out


def component_keep_reference(means, alpha, support, link, min_fraction, capacity=1024, voxel=None) -> np.ndarray:
    """(N,) bool, :func:`component_keep` by breadth-first search in numpy (float64 distances)."""
    support = np.asarray(support, bool)
    first = _voxel_first_reference(np.asarray(means, np.float32), np.asarray(alpha, np.float32), support,
                                   link / 2 if voxel is None else voxel)
    means, alpha = np.asarray(means, np.float64), np.asarray(alpha, np.float64)
    N = len(means)
    K = min(capacity, N)
    score = np.where(support, np.asarray(alpha, np.float32) + np.where(first, 2.0, 1.0).astype(np.float32), 0.0)
    idx = np.argsort(-score, kind="stable")[:K]
    idx = idx[support[idx]]
    P = means[idx]
    comp = -np.ones(len(idx), int)
    for s in range(len(idx)):
        if comp[s] >= 0:
            continue
        comp[s], todo = s, [s]
        while todo:
            a = todo.pop()
            near = np.flatnonzero((np.sum((P - P[a]) ** 2, 1) <= link * link) & (comp < 0))
            comp[near] = s
            todo.extend(near.tolist())
    label = -np.ones(N, int)
    for k in np.flatnonzero(support):
        d = np.sum((P - means[k]) ** 2, 1)
        j = int(np.argmin(d))
        if d[j] <= link * link:
            label[k] = comp[j]
    label[idx] = comp
    mass = {c: alpha[label == c].sum() for c in set(label[label >= 0].tolist())}
    top = max(mass.values()) if mass else 0.0
    return np.array([lb >= 0 and mass[lb] >= min_fraction * top for lb in label])


def grow_connected(g: Gaussians, remaining: jax.Array, members: jax.Array, link: float,
                   capacity: int) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``members`` plus every Gaussian of ``remaining`` in a spatial component (link ``link``, m;
    :func:`component_keep` labels over ``remaining``) that contains a member.

    Returns:
      (grown (N,) bool, label (N,) int32 component of each Gaussian of ``remaining``, -1 for the
      rest, part_mass (K,) opacity mass of each component in ``grown``: the whole component's
      mass when it holds a member, else 0)."""
    comp = component_keep(g.means, g.opacity(), remaining, link, 0.0, capacity)
    lab = comp.label
    K = comp.mass.shape[0]
    hit = jnp.zeros((K,), bool).at[jnp.where(members & (lab >= 0), lab, K)].set(True, mode="drop")
    grown = members | (remaining & (lab >= 0) & hit[jnp.maximum(lab, 0)])
    return grown, lab, jnp.where(hit, comp.mass, 0.0)


__all__ = ("Components", "VOXEL_BITS", "voxel_first", "component_keep", "component_keep_reference",
           "grow_connected")
