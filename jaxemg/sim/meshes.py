"""Procedural triangle meshes (vertices in metres, faces wound outward) for object parts."""
from __future__ import annotations

import math

import numpy as np


def revolved_shell(outer: np.ndarray, inner: np.ndarray, segments: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """Closed triangle mesh of a thin solid of revolution about z (e.g. a bowl wall).

    Args:
      outer: (n, 2) profile (r, z) of the outer surface from the axis (r = 0) out to the rim.
      inner: (k, 2) profile of the inner surface from the rim back to the axis (r = 0).
      segments: number of angular segments.
    Returns:
      (vertices (N, 3), faces (M, 3) int32). Profile points with r = 0 become single pole
      vertices; the profile is traversed outer then inner, so faces wind outward.
    """
    profile = np.concatenate([np.asarray(outer, np.float64), np.asarray(inner, np.float64)])
    if profile[0, 0] != 0.0 or profile[-1, 0] != 0.0:
        raise ValueError("the profile must start and end on the axis (r = 0)")
    ang = 2 * np.pi * np.arange(segments) / segments
    verts, rings = [], []
    for r, z in profile:
        if r == 0.0:
            rings.append([len(verts)])
            verts.append((0.0, 0.0, z))
        else:
            rings.append(list(range(len(verts), len(verts) + segments)))
            verts.extend((r * math.cos(a), r * math.sin(a), z) for a in ang)
    faces = []
    for a, b in zip(rings[:-1], rings[1:]):
        for j in range(segments):
            jn = (j + 1) % segments
            if len(a) == 1 and len(b) == 1:
                continue
            if len(a) == 1:
                faces.append((a[0], b[jn], b[j]))
            elif len(b) == 1:
                faces.append((a[j], a[jn], b[0]))
            else:
                faces.append((a[j], a[jn], b[jn]))
                faces.append((a[j], b[jn], b[j]))
    return np.asarray(verts, np.float64), np.asarray(faces, np.int32)
