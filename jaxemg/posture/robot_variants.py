"""Held-out robot variants: Go2 + arm models that differ from the training model (issue 33 item 1).

The deployed robot is never the training model. A :class:`RobotVariant` is a set of edits of
the posture model (``jaxemg.robot.builder.build_model``'s ``MjModel``), each outside the
training randomization (:class:`jaxemg.posture.config.RandomizationConfig`), so a policy that
only fits the training ranges shows it. Values and where they come from:

=====================  ======================  ==================  ==================================
edit                   training model / DR     variant             source
=====================  ======================  ==================  ==================================
leg joint damping      0.1 N m s/rad x 0.5-2   2.0 (20x)           Menagerie ``go2_mjx.xml`` (damping 2)
leg armature           0.01 kg m^2 x 0.9-1.2   0.03 (3x)           stress value (no published figure)
leg friction loss      0                       0.3 N m             stress value (geared motors; none
                                                                   published for the Go2)
foot contact softness  solimp 0.9 0.95 0.001,  solimp 0.015 1       Menagerie ``go2_mjx.xml`` feet
                       condim 3, priority 0    0.031, condim 6,
                                               priority 2
foot contact solref    0.02 s, 1               0.05 s, 1           stress value (2.5x the time const.)
foot margin            0                       0.001 m             Menagerie default class
floor-foot friction    0.4-1.2 (floor, DR)     0.3 (foot wins)     stress value (wet / polished floor)
motor strength         x 0.9-1.1               x 0.7 (force limit  stress value
                                               and gains)
PD gains               kp 40 x 0.85-1.15,      kp 50, kd 0.5       Menagerie ``go2_mjx.xml`` servos
                       kd 1 x 0.7-1.3
payload                0-0.6 kg, +-3 cm        1.0 kg at +5 cm x   stress value
base centre of mass    as built                +3 cm x, +2 cm y    stress value
foot radius            0.022 m                 0.025 m             stress value (worn / other feet)
=====================  ======================  ==================  ==================================

Foot contacts: the floor has contact priority 1 in the training model (MuJoCo then takes
condim, friction, solref and solimp from the floor) and the randomization writes its friction,
so every foot-contact variant raises the feet to priority 2: their parameters then decide, with
the nominal floor friction (0.8) unless the variant sets its own, and the randomized floor
friction no longer reaches the feet (margin is the larger of the two geoms' in any case). ``combined_menagerie`` is the Menagerie model's legs and feet (damping,
contact softness, PD gains), ``combined`` every edit at once. ``nominal`` changes nothing (the
reference row). :func:`apply` returns an edited copy; :func:`beyond_training` names the edits
outside a randomization config's ranges.
"""
from __future__ import annotations

import copy
import dataclasses

import mujoco
import numpy as np

from jaxemg.robot.arm_params import ARM

FEET = ("FL_foot", "FR_foot", "RL_foot", "RR_foot")
LEGS = slice(6, 18)
"""The leg dofs (after the free joint), MuJoCo order FL, FR, RL, RR."""


@dataclasses.dataclass(frozen=True)
class RobotVariant:
    """Edits of the posture model; None leaves a field as built (module docstring for values).

    Attributes: leg_damping (N m s/rad), leg_armature (kg m^2), leg_frictionloss (N m), all 12
    leg dofs; foot_solref (2,), foot_solimp (5,), foot_condim, foot_margin (m), foot_friction
    (3,: sliding, torsional, rolling; the feet get contact priority 2), foot_radius (m): the
    four foot geoms; force_scale (leg servo force limit, kp and kd), kp, kd (leg servo gains,
    absolute; applied before force_scale); payload_mass (kg) at payload_com (3,) m in the
    gripper frame; base_com_shift (3,) m, base frame.
    """

    name: str
    leg_damping: float | None = None
    leg_armature: float | None = None
    leg_frictionloss: float | None = None
    foot_solref: tuple | None = None
    foot_solimp: tuple | None = None
    foot_condim: int | None = None
    foot_margin: float | None = None
    foot_friction: tuple | None = None
    foot_radius: float | None = None
    force_scale: float | None = None
    kp: float | None = None
    kd: float | None = None
    payload_mass: float | None = None
    payload_com: tuple = (0.0, 0.0, 0.0)
    base_com_shift: tuple | None = None

    def edits(self) -> dict:
        """{field: value} of the edits this variant makes (not None)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if f.name not in ("name", "payload_com") and getattr(self, f.name) is not None}


MENAGERIE_FEET = dict(foot_solimp=(0.015, 1.0, 0.031, 0.5, 2.0), foot_condim=6, foot_margin=0.001)
VARIANTS: dict[str, RobotVariant] = {v.name: v for v in (
    RobotVariant("nominal"),
    RobotVariant("damping_menagerie", leg_damping=2.0),
    RobotVariant("armature_x3", leg_armature=0.03),
    RobotVariant("frictionloss", leg_frictionloss=0.3),
    RobotVariant("contact_menagerie", **MENAGERIE_FEET),
    RobotVariant("contact_solref", foot_solref=(0.05, 1.0)),
    RobotVariant("foot_friction_low", foot_friction=(0.3, 0.02, 0.01)),
    RobotVariant("motor_weak", force_scale=0.7),
    RobotVariant("pd_menagerie", kp=50.0, kd=0.5),
    RobotVariant("payload_heavy", payload_mass=1.0, payload_com=(0.05, 0.0, 0.0)),
    RobotVariant("com_shift", base_com_shift=(0.03, 0.02, 0.0)),
    RobotVariant("foot_radius", foot_radius=0.025),
    RobotVariant("combined_menagerie", leg_damping=2.0, kp=50.0, kd=0.5, **MENAGERIE_FEET),
    RobotVariant("combined", leg_damping=2.0, leg_armature=0.03, leg_frictionloss=0.3, foot_solref=(0.05, 1.0),
                 foot_friction=(0.3, 0.02, 0.01), force_scale=0.7, kp=50.0, kd=0.5, payload_mass=1.0,
                 payload_com=(0.05, 0.0, 0.0), base_com_shift=(0.03, 0.02, 0.0), foot_radius=0.025,
                 **MENAGERIE_FEET),
)}
"""The held-out set (module docstring), by name."""


def resolve(names: str) -> list[RobotVariant]:
    """Variants of a comma-separated list of names ("all": every one, nominal first); ValueError
    naming an unknown one and the known ones."""
    if names.strip() == "all":
        return list(VARIANTS.values())
    out = []
    for n in (x.strip() for x in names.split(",") if x.strip()):
        if n not in VARIANTS:
            raise ValueError(f"unknown robot variant {n!r}; known: {', '.join(VARIANTS)} (or 'all')")
        out.append(VARIANTS[n])
    if not out:
        raise ValueError("no robot variant named")
    return out


def _ids(model: mujoco.MjModel, kind, names) -> list[int]:
    ids = [mujoco.mj_name2id(model, kind, n) for n in names]
    if min(ids) < 0:
        raise ValueError(f"the model has no {names[ids.index(min(ids))]!r}: not the posture model")
    return ids


def apply(variant: RobotVariant, model: mujoco.MjModel) -> mujoco.MjModel:
    """A copy of the posture ``model`` with ``variant``'s edits (the input is not changed)."""
    m = copy.deepcopy(model)
    v = variant
    feet = _ids(m, mujoco.mjtObj.mjOBJ_GEOM, FEET)
    for field, attr in (("leg_damping", "dof_damping"), ("leg_armature", "dof_armature"),
                        ("leg_frictionloss", "dof_frictionloss")):
        if getattr(v, field) is not None:
            getattr(m, attr)[LEGS] = getattr(v, field)
    for field, attr in (("foot_solref", "geom_solref"), ("foot_solimp", "geom_solimp"),
                        ("foot_condim", "geom_condim"), ("foot_margin", "geom_margin")):
        if getattr(v, field) is not None:
            getattr(m, attr)[feet] = getattr(v, field)
    if any(x is not None for x in (v.foot_solref, v.foot_solimp, v.foot_condim, v.foot_friction)):
        # the floor has priority 1: contact parameters come from the higher-priority geom, so the
        # feet's own only count with priority 2 (their friction then too: the nominal floor's
        # unless the variant sets it; the randomized floor friction no longer reaches the feet)
        m.geom_priority[feet] = 2
        floor = _ids(m, mujoco.mjtObj.mjOBJ_GEOM, ("floor",))[0]
        m.geom_friction[feet] = model.geom_friction[floor] if v.foot_friction is None else v.foot_friction
    if v.foot_radius is not None:
        m.geom_size[feet, 0] = v.foot_radius
        m.geom_rbound[feet] = v.foot_radius
    kp = float(m.actuator_gainprm[0, 0]) if v.kp is None else v.kp
    kd = float(-m.actuator_biasprm[0, 2]) if v.kd is None else v.kd
    s = 1.0 if v.force_scale is None else v.force_scale
    m.actuator_gainprm[:12, 0] = kp * s
    m.actuator_biasprm[:12, 1] = -kp * s
    m.actuator_biasprm[:12, 2] = -kd * s
    m.actuator_forcerange[:12] *= s
    if v.payload_mass:
        g = _ids(m, mujoco.mjtObj.mjOBJ_BODY, (ARM.links[-1].name,))[0]
        m0, c0 = float(m.body_mass[g]), m.body_ipos[g].copy()
        m.body_mass[g] = m0 + v.payload_mass
        m.body_ipos[g] = (m0 * c0 + v.payload_mass * np.asarray(v.payload_com)) / (m0 + v.payload_mass)
    if v.base_com_shift is not None:
        m.body_ipos[_ids(m, mujoco.mjtObj.mjOBJ_BODY, ("base",))[0]] += np.asarray(v.base_com_shift)
    return m


FIXED_BY = {"leg_damping": ("damping_scale",), "leg_armature": ("armature_scale",), "kp": ("kp_scale",),
            "kd": ("kd_scale",), "force_scale": ("motor_strength",), "payload_mass": ("payload_mass",),
            "foot_solref": ("contact_time_scale",), "foot_solimp": ("contact_dmin_scale", "contact_width_scale"),
            "foot_friction": ("floor_friction",)}
"""Variant edit -> the randomization ranges it fixes (:func:`fixed_randomization`)."""


def _floor(model: mujoco.MjModel) -> int:
    """The floor geom's id (what ``model_info`` names floor_geom; without its kinematics)."""
    return _ids(model, mujoco.mjtObj.mjOBJ_GEOM, ("floor",))[0]


def fixed_randomization(variant: RobotVariant, dr, model: mujoco.MjModel):
    """``dr`` (a RandomizationConfig) with the ranges of what ``variant`` edits pinned to the
    variant's value: scales to 1, the payload range to 0 kg, the floor friction to ``model``'s.
    A variant is one robot: a 20x damping variant under a training range of up to 10x would
    otherwise be evaluated at up to 200x; the other randomization (masses, pushes, noise,
    latency, what the variant leaves as built) stays on."""
    pinned = {}
    for field in variant.edits():
        for name in FIXED_BY.get(field, ()):
            if name == "payload_mass":
                pinned[name] = (0.0, 0.0)
            elif name == "floor_friction":
                f = float(model.geom_friction[_floor(model), 0])
                pinned[name] = (f, f)
            else:
                pinned[name] = (1.0, 1.0)
    return dataclasses.replace(dr, **pinned)


def beyond_training(variant: RobotVariant, model: mujoco.MjModel, dr) -> list[str]:
    """The edits of ``variant`` outside the ranges of ``dr`` (a RandomizationConfig) around the
    training ``model``, or with no randomization at all (condim, margin, friction loss, foot
    radius, base centre of mass). Foot solref / solimp are compared with the floor's, whose
    time constant, dmin and width the training randomizes (the floor has contact priority 1)."""
    out = []
    d0, a0 = float(model.dof_damping[6]), float(model.dof_armature[6])
    kp0, kd0 = float(model.actuator_gainprm[0, 0]), float(-model.actuator_biasprm[0, 2])
    floor = _floor(model)
    solref0, solimp0 = model.geom_solref[floor], model.geom_solimp[floor]
    out_of = lambda x, r: not r[0] * (1 - 1e-9) <= x <= r[1] * (1 + 1e-9)  # noqa: E731
    for field, value in variant.edits().items():
        if field == "leg_damping":
            bad = out_of(value / d0, dr.damping_scale)
        elif field == "leg_armature":
            bad = out_of(value / a0, dr.armature_scale)
        elif field == "force_scale":
            bad = out_of(value, dr.motor_strength)
        elif field == "kp":
            bad = out_of(value / kp0, dr.kp_scale)
        elif field == "kd":
            bad = out_of(value / kd0, dr.kd_scale)
        elif field == "payload_mass":
            bad = out_of(value, dr.payload_mass) or any(out_of(c, dr.payload_com) for c in variant.payload_com)
        elif field == "foot_friction":
            bad = out_of(value[0], dr.floor_friction)
        elif field == "foot_solref":     # the training randomizes the floor's time constant only
            bad = out_of(value[0] / solref0[0], dr.contact_time_scale) or value[1] != solref0[1]
        elif field == "foot_solimp":     # ... and the floor's solimp dmin and width
            bad = (out_of(value[0] / solimp0[0], dr.contact_dmin_scale)
                   or out_of(value[2] / solimp0[2], dr.contact_width_scale)
                   or not np.allclose([value[1], *value[3:]], [solimp0[1], *solimp0[3:]]))
        else:
            bad = True              # not randomized in training
        if bad:
            out.append(field)
    return out
