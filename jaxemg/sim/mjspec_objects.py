"""Writing object descriptions into a ``mujoco.MjSpec``: geoms, procedural meshes, textures
and materials (:func:`add_object`, :func:`add_texture_material`)."""
from __future__ import annotations

import mujoco
import numpy as np

from jaxemg.sim.objects import ObjectModel, Texture


_GEOM_TYPES = {
    "box": mujoco.mjtGeom.mjGEOM_BOX, "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
    "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE, "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
    "ellipsoid": mujoco.mjtGeom.mjGEOM_ELLIPSOID, "mesh": mujoco.mjtGeom.mjGEOM_MESH,
}
_BUILTINS = {"checker": mujoco.mjtBuiltin.mjBUILTIN_CHECKER, "gradient": mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
             "flat": mujoco.mjtBuiltin.mjBUILTIN_FLAT}


def add_texture_material(spec: mujoco.MjSpec, name: str, tex: Texture) -> str:
    """Adds texture ``name`` and material ``name`` using it; returns the material name."""
    t = spec.add_texture()
    t.name, t.type = name, mujoco.mjtTexture.mjTEXTURE_2D
    if tex.builtin == "data":
        img = np.ascontiguousarray(np.asarray(tex.image, np.uint8))
        if img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(f"texture {name}: image must be (h, w, 3) uint8, got {img.shape}")
        t.width, t.height, t.nchannel = img.shape[1], img.shape[0], 3
        t.data = img.tobytes()
    else:
        t.builtin = _BUILTINS[tex.builtin]
        t.width = t.height = int(tex.size)
        t.rgb1, t.rgb2 = list(tex.rgb1), list(tex.rgb2)
    m = spec.add_material()
    m.name = name
    m.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = name
    m.texrepeat = list(tex.repeat)
    m.texuniform = False
    return name


def add_object(spec: mujoco.MjSpec, body: mujoco.MjsBody, obj: ObjectModel, prefix: str) -> list[str]:
    """Adds the parts of ``obj`` as geoms of ``body`` (object frame = body frame).

    Geoms are named ``f"{prefix}/{i}"`` (i = part index), meshes, textures and materials
    ``f"{prefix}/mesh{i}"`` / ``f"{prefix}/tex{i}"``. Geoms are in group 0 and collide by
    default (static bodies: no joints are added). Returns the geom names in part order.
    """
    names = []
    for i, part in enumerate(obj.parts):
        g = body.add_geom()
        g.name = f"{prefix}/{i}"
        g.type = _GEOM_TYPES[part.type]
        g.pos, g.quat = list(part.pos), list(part.quat)
        g.rgba = list(part.rgba)
        if part.type == "mesh":
            mesh = spec.add_mesh()
            mesh.name = f"{prefix}/mesh{i}"
            mesh.uservert = np.asarray(part.vertices, np.float64).reshape(-1).tolist()
            mesh.userface = np.asarray(part.faces, np.int32).reshape(-1).tolist()
            mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
            g.meshname = mesh.name
        else:
            size = list(part.size) + [0.0] * (3 - len(part.size))
            g.size = size[:3]
        if part.texture is not None:
            g.material = add_texture_material(spec, f"{prefix}/tex{i}", part.texture)
            g.rgba = [1.0, 1.0, 1.0, 1.0]  # the texture carries the colour
        names.append(g.name)
    return names
