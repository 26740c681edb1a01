"""Builds the Go2 + arm MuJoCo model from the parameter tables, with ``mujoco.MjSpec``.

The model is MJX-friendly: only the four foot spheres and the trunk box collide,
and only with the world (floor, optional platform); all robot-robot pairs are off
by collision bits (robot geoms ``contype=1, conaffinity=2``, world geoms
``contype=2, conaffinity=1``). Leg and arm links carry visual capsules only, unless
``SceneParams.arm_collisions`` lets the arm's capsules and finger pads collide with the world.

Joint layout of the compiled model (MuJoCo order):
  qpos[0:7]   free joint "root": base position (world, m) + quaternion wxyz
  qpos[7:19]  legs FL, FR, RL, RR x (hip, thigh, calf)
  qpos[19:25] arm joints J1..J6
  qpos[25:27] gripper fingers (left, right), metres of opening per finger
Actuators (ctrl) are position servos in the same order: 12 legs, 6 arm, 2 fingers.

Use :func:`build_model` for a compiled ``MjModel``; ``python -m jaxemg.robot.builder
--out go2_arm.xml`` writes the MJCF for inspection.
"""
from __future__ import annotations

import argparse
import dataclasses
import mujoco
import numpy as np

from jaxemg.robot.arm_params import ARM, ArmParams
from jaxemg.robot.go2_params import GO2, LEG_JOINTS, LEGS, Go2Params, Inertial
from jaxemg.robot.transforms import camera_rotation

ROBOT_CONTYPE, ROBOT_CONAFFINITY = 1, 2
WORLD_CONTYPE, WORLD_CONAFFINITY = 2, 1
GRIPPER_PALM_GAP = 0.045
"""m: the last arm link's collision capsule ends this far short of the TCP; with its 2 cm radius it
reaches 0.5 cm short of the finger pads' top (the pads span +-2 cm about the TCP)."""

NQ_BASE, NQ_LEGS, NQ_ARM, NQ_FINGERS = 7, 12, 6, 2
LEG_QPOS = slice(7, 19)
ARM_QPOS = slice(19, 25)
FINGER_QPOS = slice(25, 27)
LEG_QVEL = slice(6, 18)
ARM_QVEL = slice(18, 24)
LEG_CTRL = slice(0, 12)
ARM_CTRL = slice(12, 18)
FINGER_CTRL = slice(18, 20)

FOOT_SITES: tuple[str, ...] = tuple(f"{leg}_foot" for leg in LEGS)
FOOT_GEOMS: tuple[str, ...] = tuple(f"{leg}_foot" for leg in LEGS)


@dataclasses.dataclass(frozen=True)
class LegGains:
    """PD gains of the leg position servos (MuJoCo ``general`` actuators, affine bias).

    Attributes:
      kp: Nm/rad. Stiffer than typical locomotion gains (20-40) because the posture
        task holds static poses under an arm payload; the residual policy adds the rest.
      kd: Nm s/rad.
    """

    kp: float = 40.0
    kd: float = 1.0


@dataclasses.dataclass(frozen=True)
class SceneParams:
    """World around the robot.

    Attributes:
      platform_height: top of a box platform/table in metres, or None for a flat floor.
        The paper's height-shift tests use 0.30, 0.60 and 0.75.
      platform_pos: (x, y) centre of the platform in the world frame, metres.
      platform_half: (x, y) half-extents of the platform top, metres.
      floor_friction: sliding friction of the floor (floor has priority, so it wins
        over the foot friction; randomized per env by the posture env).
      timestep: physics step, seconds (5 substeps per 50 Hz control step at 0.004).
      solver_iterations: constraint solver iterations (MJX cost grows with it).
      ls_iterations: line-search iterations of the Newton solver.
      arm_collisions: give the arm links' capsules and the finger pads collisions with the world
        (floor, platform; bits: ``contype 0, conaffinity`` = the world's ``contype``), still none
        with the robot. Off for posture training (the arm is visual there and MJX stays cheap);
        on where the arm works near the platform (issue 32: an arm that passes through the
        platform makes a collision-free rate meaningless).
    """

    platform_height: float | None = None
    platform_pos: tuple[float, float] = (0.75, 0.0)
    platform_half: tuple[float, float] = (0.25, 0.35)
    floor_friction: float = 0.8
    timestep: float = 0.004
    solver_iterations: int = 1
    ls_iterations: int = 5
    arm_collisions: bool = False


def _set_inertial(body: mujoco.MjsBody, inertial: Inertial) -> None:
    body.explicitinertial = True
    body.mass = inertial.mass
    body.ipos = list(inertial.com)
    body.iquat = list(inertial.quat)
    body.inertia = list(inertial.diag)


def _visual_capsule(body, start, end, radius, rgba) -> None:
    g = body.add_geom()
    g.type = mujoco.mjtGeom.mjGEOM_CAPSULE
    g.fromto = list(start) + list(end)
    g.size = [radius, 0, 0]
    g.contype, g.conaffinity, g.group = 0, 0, 1
    g.rgba = list(rgba)
    g.mass = 0.0


def _position_actuator(spec, name, joint, kp, kd, ctrlrange, force_limit) -> None:
    a = spec.add_actuator()
    a.name = name
    a.target = joint
    a.trntype = mujoco.mjtTrn.mjTRN_JOINT
    a.gaintype = mujoco.mjtGain.mjGAIN_FIXED
    a.biastype = mujoco.mjtBias.mjBIAS_AFFINE
    a.gainprm = [kp] + [0.0] * 9
    a.biasprm = [0.0, -kp, -kd] + [0.0] * 7
    a.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
    a.ctrlrange = list(ctrlrange)
    a.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
    a.forcerange = [-force_limit, force_limit]


def _add_go2(spec, go2: Go2Params, gains: LegGains):
    base = spec.worldbody.add_body()
    base.name = "base"
    base.pos = [0, 0, 0.4]
    _set_inertial(base, go2.base)
    fj = base.add_freejoint()
    fj.name = "root"
    box = base.add_geom()
    box.name = "base_box"
    box.type = mujoco.mjtGeom.mjGEOM_BOX
    box.size = list(go2.base_box_half)
    box.contype, box.conaffinity, box.condim = ROBOT_CONTYPE, ROBOT_CONAFFINITY, 3
    box.rgba = [0.15, 0.15, 0.17, 1]
    imu = base.add_site()
    imu.name = "imu"
    imu.pos = list(go2.imu_pos)
    ranges = {"hip": go2.hip_range, "calf": go2.calf_range}
    for leg in LEGS:
        lp = go2.legs[leg]
        hip = base.add_body()
        hip.name, hip.pos = f"{leg}_hip", list(lp.hip_pos)
        _set_inertial(hip, lp.hip)
        thigh = hip.add_body()
        thigh.name, thigh.pos = f"{leg}_thigh", list(lp.thigh_pos)
        _set_inertial(thigh, lp.thigh)
        calf = thigh.add_body()
        calf.name, calf.pos = f"{leg}_calf", list(lp.calf_pos)
        _set_inertial(calf, lp.calf)
        axes = {"hip": [1, 0, 0], "thigh": [0, 1, 0], "calf": [0, 1, 0]}
        jranges = {"hip": ranges["hip"], "thigh": lp.thigh_range, "calf": ranges["calf"]}
        for jname, body in zip(LEG_JOINTS, (hip, thigh, calf)):
            j = body.add_joint()
            j.name = f"{leg}_{jname}_joint"
            j.type = mujoco.mjtJoint.mjJNT_HINGE
            j.axis = axes[jname]
            j.range = list(jranges[jname])
            j.limited = mujoco.mjtLimited.mjLIMITED_TRUE
            j.armature = go2.armature
            j.damping = [go2.damping, 0.0, 0.0]
            j.frictionloss = go2.frictionloss
        _visual_capsule(hip, (0, 0, 0), lp.thigh_pos, 0.035, (0.3, 0.3, 0.32, 1))
        _visual_capsule(thigh, (0, 0, 0), lp.calf_pos, 0.022, (0.75, 0.75, 0.78, 1))
        _visual_capsule(calf, (0, 0, 0), lp.foot_pos, 0.014, (0.2, 0.2, 0.22, 1))
        foot = calf.add_geom()
        foot.name = f"{leg}_foot"
        foot.type = mujoco.mjtGeom.mjGEOM_SPHERE
        foot.size = [go2.foot_radius, 0, 0]
        foot.pos = list(lp.foot_pos)
        foot.contype, foot.conaffinity, foot.condim = ROBOT_CONTYPE, ROBOT_CONAFFINITY, 3
        foot.friction = [0.8, 0.02, 0.01]
        foot.rgba = [0.1, 0.1, 0.1, 1]
        site = calf.add_site()
        site.name, site.pos = f"{leg}_foot", list(lp.foot_pos)
    for leg in LEGS:
        for jname, limit in zip(LEG_JOINTS, go2.torque_limit):
            joint = f"{leg}_{jname}_joint"
            jr = {"hip": go2.hip_range, "thigh": go2.legs[leg].thigh_range, "calf": go2.calf_range}[jname]
            _position_actuator(spec, f"{leg}_{jname}", joint, gains.kp, gains.kd, jr, limit)
    return base


def _rot_to_quat(R: np.ndarray) -> list[float]:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(R, np.float64).reshape(9))
    return q.tolist()


def _add_arm(spec, base, arm: ArmParams):
    mount = base.add_body()
    mount.name, mount.pos = "arm_mount", list(arm.mount_pos)
    _set_inertial(mount, Inertial(arm.mount_mass, (0, 0, 0.005), (1, 0, 0, 0), (5e-5, 5e-5, 8e-5)))
    parent = mount
    for link in arm.links:
        body = parent.add_body()
        body.name, body.pos = link.name, list(link.pos)
        _set_inertial(body, Inertial(link.mass, link.com, (1, 0, 0, 0), link.inertia))
        j = body.add_joint()
        j.name = f"{link.name}_joint"
        j.type = mujoco.mjtJoint.mjJNT_HINGE
        j.axis = list(link.axis)
        j.range = list(link.range)
        j.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        j.armature, j.damping = 0.005, [0.1, 0.0, 0.0]
        parent = body
    # Visual capsules along each link to the next joint origin.
    bodies = [spec.body(l.name) for l in arm.links]
    for i, body in enumerate(bodies):
        end = arm.links[i + 1].pos if i + 1 < len(arm.links) else arm.tcp_pos
        if any(abs(e) > 0 for e in end):
            _visual_capsule(body, (0, 0, 0), end, 0.025 if i < 3 else 0.02, (0.85, 0.85, 0.9, 1))
    gripper = bodies[-1]
    for side, sign in (("left", 1.0), ("right", -1.0)):
        f = gripper.add_body()
        f.name = f"finger_{side}"
        f.pos = [arm.tcp_pos[0], sign * 0.005, 0.0]
        _set_inertial(f, Inertial(arm.finger_mass, (0, sign * 0.005, 0), (1, 0, 0, 0), (1e-5, 1e-5, 1e-5)))
        j = f.add_joint()
        j.name = f"finger_{side}_joint"
        j.type = mujoco.mjtJoint.mjJNT_SLIDE
        j.axis = [0, sign, 0]
        j.range = list(arm.finger_range)
        j.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        j.armature, j.damping = 0.001, [1.0, 0.0, 0.0]
        g = f.add_geom()
        g.type = mujoco.mjtGeom.mjGEOM_BOX
        g.size = [0.02, 0.004, 0.012]
        g.pos = [0.0, sign * 0.004, 0.0]
        g.contype, g.conaffinity, g.group = 0, 0, 1
        g.rgba = [0.2, 0.2, 0.25, 1]
        g.mass = 0.0
    tcp = gripper.add_site()
    tcp.name, tcp.pos = "tcp", list(arm.tcp_pos)
    R_mj, R_cv = camera_rotation(arm.camera_pitch)
    cam = gripper.add_camera()
    cam.name, cam.pos, cam.quat, cam.fovy = "wrist_cam", list(arm.camera_pos), _rot_to_quat(R_mj), arm.camera_fovy
    cs = gripper.add_site()
    cs.name, cs.pos, cs.quat = "wrist_cam_cv", list(arm.camera_pos), _rot_to_quat(R_cv)
    for link in arm.links:
        _position_actuator(spec, link.name, f"{link.name}_joint", link.kp, link.kd, link.range, link.torque_limit)
    for side in ("left", "right"):
        _position_actuator(spec, f"finger_{side}", f"finger_{side}_joint", arm.finger_kp, 5.0,
                           arm.finger_range, arm.finger_force)


def _add_world(spec, scene: SceneParams) -> None:
    spec.option.timestep = scene.timestep
    spec.option.iterations = scene.solver_iterations
    spec.option.ls_iterations = scene.ls_iterations
    spec.option.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
    spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 960
    floor = spec.worldbody.add_geom()
    floor.name = "floor"
    floor.type = mujoco.mjtGeom.mjGEOM_PLANE
    floor.size = [0, 0, 0.05]
    floor.contype, floor.conaffinity, floor.condim = WORLD_CONTYPE, WORLD_CONAFFINITY, 3
    floor.priority = 1
    floor.friction = [scene.floor_friction, 0.02, 0.01]
    floor.rgba = [0.55, 0.6, 0.65, 1]
    light = spec.worldbody.add_light()
    light.pos, light.dir = [0, 0, 3], [0, 0, -1]
    if scene.platform_height is not None:
        if not 0.0 < scene.platform_height < 2.0:
            raise ValueError(f"platform_height must be in (0, 2) m, got {scene.platform_height}")
        h = scene.platform_height / 2
        p = spec.worldbody.add_geom()
        p.name = "platform"
        p.type = mujoco.mjtGeom.mjGEOM_BOX
        p.size = [scene.platform_half[0], scene.platform_half[1], h]
        p.pos = [scene.platform_pos[0], scene.platform_pos[1], h]
        p.contype, p.conaffinity, p.condim = WORLD_CONTYPE, WORLD_CONAFFINITY, 3
        p.rgba = [0.6, 0.45, 0.3, 1]
    target = spec.worldbody.add_body()
    target.name, target.mocap = "target", True
    tg = target.add_geom()
    tg.name = "target"
    tg.type = mujoco.mjtGeom.mjGEOM_SPHERE
    tg.size = [0.03, 0, 0]
    tg.contype, tg.conaffinity, tg.group = 0, 0, 1
    tg.rgba = [0.95, 0.8, 0.1, 1]
    tg.mass = 0.0


def _arm_collide_with_world(spec, arm: ArmParams) -> None:
    """The arm links' capsules and the finger pads collide with world geoms (SceneParams.arm_collisions).

    The last link's visual capsule reaches the TCP, between the pads, where a grasped object
    sits; its collision stand-in is a capsule of the same radius that ends
    ``GRIPPER_PALM_GAP`` short of the TCP (at the top of the pads), invisible."""
    for name in [link.name for link in arm.links[:-1]] + ["finger_left", "finger_right"]:
        for g in spec.body(name).geoms:
            g.contype, g.conaffinity = 0, WORLD_CONTYPE
    last = spec.body(arm.links[-1].name)
    tcp = np.asarray(arm.tcp_pos, np.float64)
    end = tcp * max(0.0, 1.0 - GRIPPER_PALM_GAP / float(np.linalg.norm(tcp)))
    g = last.add_geom()
    g.name, g.type = f"{arm.links[-1].name}_collision", mujoco.mjtGeom.mjGEOM_CAPSULE
    g.fromto = [0.0, 0.0, 0.0] + end.tolist()
    g.size = [0.02, 0, 0]
    g.contype, g.conaffinity, g.group = 0, WORLD_CONTYPE, 3
    g.rgba = [0.5, 0.5, 0.5, 0.0]
    g.mass = 0.0


def build_spec(scene: SceneParams = SceneParams(), go2: Go2Params = GO2, arm: ArmParams = ARM,
               gains: LegGains = LegGains(), keyframes: bool = True) -> mujoco.MjSpec:
    """Returns an ``MjSpec`` of the Go2 with the arm in ``scene``.

    With ``keyframes`` the spec carries ``stand``, ``crouch`` and ``home`` keyframes
    whose base height puts the lowest foot sphere exactly on the floor (computed
    from the kinematics, see :mod:`jaxemg.robot.poses`).
    """
    spec = mujoco.MjSpec()
    spec.modelname = "go2_arm"
    spec.compiler.degree = False  # every angle in the tables is in radians
    _add_world(spec, scene)
    base = _add_go2(spec, go2, gains)
    _add_arm(spec, base, arm)
    if scene.arm_collisions:
        _arm_collide_with_world(spec, arm)
    if keyframes:
        from jaxemg.robot import poses  # local import: poses compiles a key-free model

        model = spec.compile()
        for name, legs in poses.NOMINAL_POSES.items():
            qpos = poses.standing_qpos(model, legs, arm.stow)
            key = spec.add_key()
            key.name = name
            key.qpos = qpos.tolist()
            key.ctrl = np.concatenate([legs, arm.stow, [0.0, 0.0]]).tolist()
    return spec


def build_model(scene: SceneParams = SceneParams(), go2: Go2Params = GO2, arm: ArmParams = ARM,
                gains: LegGains = LegGains()) -> mujoco.MjModel:
    """Compiled ``MjModel`` of the Go2 + arm in ``scene`` (see :func:`build_spec`)."""
    return build_spec(scene, go2, arm, gains).compile()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Write the Go2 + arm MJCF built from the parameter tables.")
    parser.add_argument("--out", required=True, help="output .xml path")
    parser.add_argument("--platform-height", type=float, default=None, help="platform top height, m")
    args = parser.parse_args(argv)
    spec = build_spec(SceneParams(platform_height=args.platform_height))
    with open(args.out, "w") as f:
        f.write(spec.to_xml())
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
