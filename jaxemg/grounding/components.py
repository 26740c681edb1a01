"""Spatial connected components of a localization support (pure JAX, static shapes).

Why: in clutter a few Gaussians of an occluder right in front of the target (a mug's rim seen
against a plush toy) take the target's features, and the support's box stretches over them
(measured 6 cm of error on a 10 cm deep toy). Those strays are joined to the target by no chain
of nearby Gaussians, while every part of a real object is (an object cut in two by an occluder
leaves two large parts, both kept).

Algorithm (:func:`component_keep`):

1. the support's ``capacity`` most opaque Gaussians are the graph's nodes (fixed K, the rest
   join later); edges link nodes closer than ``link`` (m);
2. labels = the smallest node index reachable (min-label propagation with pointer jumping in a
   ``lax.while_loop``, at most ``max_iters`` rounds; converged when no label changes);
3. every support Gaussian takes the label of its nearest node if that node is within ``link``
   (nodes take their own); others get no label and are dropped;
4. component mass = sum of alpha over its Gaussians; a component is kept when its mass is at
   least ``min_fraction`` of the heaviest one's.

``component_keep_reference`` is the same with a Python BFS, for tests.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct


@struct.dataclass
class Components:
    """keep: (N,) bool support Gaussians kept; label: (N,) int32 component (node index of its
    smallest member, -1 = none); mass: (K,) alpha mass per label; num_components: () int32
    components with mass > 0; dropped_mass: () alpha mass removed; converged: () bool (the
    propagation ended before max_iters); overflow: () bool (support larger than capacity: the
    rest joined through their nearest node)."""

    keep: jax.Array
    label: jax.Array
    mass: jax.Array
    num_components: jax.Array
    dropped_mass: jax.Array
    converged: jax.Array
    overflow: jax.Array


def component_keep(means: jax.Array, alpha: jax.Array, support: jax.Array, link: float,
                   min_fraction: float, capacity: int = 1024, max_iters: int = 64,
                   chunk: int = 4096) -> Components:
    """Connected components of the support (module docstring).

    Args:
      means: (N, 3) world, m; alpha: (N,) opacity in [0, 1]; support: (N,) bool;
      link: edge length, m; min_fraction: keep components with mass >= this x the largest;
      capacity: K graph nodes (static); max_iters: propagation rounds (static);
      chunk: rows per block when assigning non-node Gaussians to nodes (memory N x K / blocks).
    Returns:
      :class:`Components`.
    """
    N = means.shape[0]
    K = min(int(capacity), N)
    score = jnp.where(support, alpha + 1.0, 0.0)            # support first, most opaque first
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
                      converged=~changed, overflow=jnp.sum(support) > K)


def component_keep_reference(means, alpha, support, link, min_fraction, capacity=1024) -> np.ndarray:
    """(N,) bool, :func:`component_keep` by breadth-first search in numpy (float64)."""
    means, alpha, support = np.asarray(means, np.float64), np.asarray(alpha, np.float64), np.asarray(support, bool)
    N = len(means)
    K = min(capacity, N)
    score = np.where(support, alpha + 1.0, 0.0)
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


__all__ = ("Components", "component_keep", "component_keep_reference")
