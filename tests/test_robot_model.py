"""The project's Go2 + arm model: facts from the tables, keyframes, collisions, scenes,
and a comparison with Menagerie's go2_mjx.xml when ../shared is present."""
import mujoco
import numpy as np
import pytest

from jaxemg.robot import builder, joint_order, poses
from jaxemg.robot.arm_params import ARM
from jaxemg.robot.go2_params import GO2, LEGS


def _id(m, kind, name):
    i = mujoco.mj_name2id(m, kind, name)
    assert i >= 0, name
    return i


def _load_reference(reference_dir):
    """Menagerie's MJX Go2 without its meshes (they are not shipped with the reference)."""
    spec = mujoco.MjSpec.from_file(str(reference_dir / "go2_mjx.xml"))
    for g in list(spec.geoms):
        if g.type == mujoco.mjtGeom.mjGEOM_MESH:
            spec.delete(g)
    for mesh in list(spec.meshes):
        spec.delete(mesh)
    return spec.compile()


def test_layout_and_limits(model):
    assert (model.nq, model.nv, model.nu) == (27, 26, 20)
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(1, 13)]
    assert tuple(names) == joint_order.MUJOCO_JOINT_NAMES
    # Torque limits: hip/thigh 23.7 Nm, knee 45.43 Nm, in MuJoCo leg order.
    np.testing.assert_allclose(model.actuator_forcerange[:12, 1], np.tile([23.7, 23.7, 45.43], 4))
    np.testing.assert_allclose(model.jnt_range[1, :], GO2.hip_range)
    np.testing.assert_allclose(model.jnt_range[3, :], GO2.calf_range)
    # Angles are radians (the MJCF compiler default would read them as degrees).
    assert model.jnt_range[2, 1] == pytest.approx(3.4907)
    # Actuators target the joints of the same index.
    for a in range(12):
        assert model.actuator_trnid[a, 0] == a + 1


def test_masses(model):
    base = _id(model, mujoco.mjtObj.mjOBJ_BODY, "base")
    mount = _id(model, mujoco.mjtObj.mjOBJ_BODY, "arm_mount")
    arm_mass = model.body_subtreemass[mount]
    assert arm_mass == pytest.approx(ARM.total_mass)
    assert 1.3 < arm_mass < 1.7
    assert model.body_subtreemass[base] - arm_mass == pytest.approx(15.206, abs=1e-3)
    assert 0.45 <= ARM.reach <= 0.55


def test_collision_pairs_are_feet_and_trunk_against_world(model):
    colliding = []
    for g in range(model.ngeom):
        if model.geom_contype[g] or model.geom_conaffinity[g]:
            colliding.append(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g))
    assert sorted(colliding) == sorted(["floor", "base_box", *builder.FOOT_GEOMS])
    # Robot geoms never collide with each other, only with world geoms.
    ids = [_id(model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in ["base_box", *builder.FOOT_GEOMS]]
    for a in ids:
        for b in ids:
            ok = (model.geom_contype[a] & model.geom_conaffinity[b]) or (model.geom_contype[b] & model.geom_conaffinity[a])
            assert not ok
    floor = _id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    assert model.geom_contype[floor] & model.geom_conaffinity[ids[0]]


@pytest.mark.parametrize("key", ["stand", "crouch", "home"])
def test_keyframes_touch_floor(model, key):
    kid = _id(model, mujoco.mjtObj.mjOBJ_KEY, key)
    assert poses.foot_clearance(model, model.key_qpos[kid]) == pytest.approx(0.0, abs=1e-9)
    # All four feet touch: 0.5 mm lower gives four foot contacts, 0.5 mm higher none.
    foot_geoms = {_id(model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in builder.FOOT_GEOMS}
    data = mujoco.MjData(model)
    for dz, expect in ((-5e-4, foot_geoms), (5e-4, set())):
        mujoco.mj_resetDataKeyframe(model, data, kid)
        data.qpos[2] += dz
        mujoco.mj_forward(model, data)
        touching = {int(g) for c in data.contact[:data.ncon] for g in c.geom} & foot_geoms
        assert touching == expect, (key, dz)


def test_mode_heights(model):
    h = poses.mode_heights(model)
    assert h["stand"] - h["crouch"] > 0.12
    # The published home pose (0, 0.9, -1.8) stands 0.288 m high, 1.8 cm above Menagerie's 0.27.
    assert h["home"] == pytest.approx(0.288, abs=1e-3)


def test_platform_scene_and_camera():
    m = builder.build_model(builder.SceneParams(platform_height=0.6))
    g = _id(m, mujoco.mjtObj.mjOBJ_GEOM, "platform")
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    assert d.geom_xpos[g, 2] + m.geom_size[g, 2] == pytest.approx(0.6)
    _id(m, mujoco.mjtObj.mjOBJ_CAMERA, "wrist_cam")
    _id(m, mujoco.mjtObj.mjOBJ_SITE, "wrist_cam_cv")
    with pytest.raises(ValueError, match="platform_height"):
        builder.build_model(builder.SceneParams(platform_height=-0.1))


def test_arm_collisions_reach_the_platform_and_never_the_robot():
    """SceneParams.arm_collisions: arm poses that put the gripper into a 35 cm platform in front
    of the standing robot (its near edge 20 cm ahead) touch it with arm geoms (and only world
    geoms); the default model lets the same poses pass through (no arm contacts at all)."""
    scene = dict(platform_height=0.35, platform_pos=(0.45, 0.0))
    on, off = (builder.build_model(builder.SceneParams(**scene, arm_collisions=a)) for a in (True, False))
    arm_bodies = {_id(on, mujoco.mjtObj.mjOBJ_BODY, n) for n in [*(l.name for l in ARM.links), "finger_left",
                                                                   "finger_right"]}
    world = {_id(on, mujoco.mjtObj.mjOBJ_GEOM, n) for n in ("floor", "platform")}
    platform = _id(on, mujoco.mjtObj.mjOBJ_GEOM, "platform")
    stand = _id(on, mujoco.mjtObj.mjOBJ_KEY, "stand")
    rng = np.random.default_rng(0)
    hits = 0
    for _ in range(300):
        q = rng.uniform([link.range[0] for link in ARM.links], [link.range[1] for link in ARM.links])
        arm_contacts = {}
        for m in (on, off):
            d = mujoco.MjData(m)
            mujoco.mj_resetDataKeyframe(m, d, stand)
            d.qpos[builder.ARM_QPOS] = q
            mujoco.mj_forward(m, d)
            pairs = [tuple(int(g) for g in c.geom) for c in d.contact[:d.ncon]]
            arm_contacts[m is on] = [(a, b) for a, b in pairs
                                     if m.geom_bodyid[a] in arm_bodies or m.geom_bodyid[b] in arm_bodies]
        assert arm_contacts[False] == []
        for a, b in arm_contacts[True]:          # an arm geom and a world geom, never two robot geoms
            other = b if on.geom_bodyid[a] in arm_bodies else a
            assert other in world, (a, b)
        hits += any(platform in p for p in arm_contacts[True])
    assert hits >= 10, hits


def test_camera_frames_agree(model):
    """The MuJoCo camera (looks along -z, y up) and the OpenCV site (z forward, y down)
    describe the same optical axis."""
    d = mujoco.MjData(model)
    mujoco.mj_forward(model, d)
    cam = _id(model, mujoco.mjtObj.mjOBJ_CAMERA, "wrist_cam")
    site = _id(model, mujoco.mjtObj.mjOBJ_SITE, "wrist_cam_cv")
    Rc = d.cam_xmat[cam].reshape(3, 3)
    Rs = d.site_xmat[site].reshape(3, 3)
    np.testing.assert_allclose(Rs[:, 2], -Rc[:, 2], atol=1e-9)
    np.testing.assert_allclose(Rs[:, 1], -Rc[:, 1], atol=1e-9)
    np.testing.assert_allclose(Rs[:, 0], Rc[:, 0], atol=1e-9)
    np.testing.assert_allclose(d.site_xpos[site], d.cam_xpos[cam], atol=1e-12)


def test_joint_order_maps_roundtrip():
    x = np.arange(12)
    sdk = joint_order.mujoco_to_sdk(x)
    assert list(sdk[:3]) == [3, 4, 5]  # SDK starts with FR, which is MuJoCo's second leg
    np.testing.assert_array_equal(joint_order.sdk_to_mujoco(sdk), x)
    with pytest.raises(ValueError, match="12 leg joints"):
        joint_order.mujoco_to_sdk(np.zeros(11))


def test_matches_menagerie(model, reference_dir):
    ref = _load_reference(reference_dir)
    # Per-body mass, inertia and offsets of the Go2 bodies.
    for name in ["base"] + [f"{leg}_{part}" for leg in LEGS for part in ("hip", "thigh", "calf")]:
        a = _id(model, mujoco.mjtObj.mjOBJ_BODY, name)
        b = _id(ref, mujoco.mjtObj.mjOBJ_BODY, name)
        assert model.body_mass[a] == pytest.approx(ref.body_mass[b], rel=1e-6), name
        np.testing.assert_allclose(model.body_inertia[a], ref.body_inertia[b], rtol=1e-5, err_msg=name)
        np.testing.assert_allclose(model.body_ipos[a], ref.body_ipos[b], atol=1e-6, err_msg=name)
        if name != "base":
            np.testing.assert_allclose(model.body_pos[a], ref.body_pos[b], atol=1e-9, err_msg=name)
    ref_base = _id(ref, mujoco.mjtObj.mjOBJ_BODY, "base")
    mount = _id(model, mujoco.mjtObj.mjOBJ_BODY, "arm_mount")
    base = _id(model, mujoco.mjtObj.mjOBJ_BODY, "base")
    assert model.body_subtreemass[base] - model.body_subtreemass[mount] == pytest.approx(
        ref.body_subtreemass[ref_base], rel=1e-6)
    # Joint ranges (the reference's thigh classes are swapped between legs; compare the knee and hip).
    for leg in LEGS:
        for j in ("hip", "calf"):
            a = _id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{leg}_{j}_joint")
            b = _id(ref, mujoco.mjtObj.mjOBJ_JOINT, f"{leg}_{j}_joint")
            np.testing.assert_allclose(model.jnt_range[a], ref.jnt_range[b], atol=1e-6)
    # Feet at the home pose, base frame: our foot sites sit at the foot sphere centres; the
    # reference's foot sphere geoms are the same physical points (its *_foot sites are offset
    # 1.8 cm back and 1 cm down from its own spheres, so the spheres are the comparable thing).
    qa = poses.standing_qpos(model, poses.NOMINAL_POSES["home"])
    da = mujoco.MjData(model)
    da.qpos[:] = qa
    mujoco.mj_kinematics(model, da)
    db = mujoco.MjData(ref)
    db.qpos[:7] = qa[:7]
    db.qpos[7:19] = poses.NOMINAL_POSES["home"]
    mujoco.mj_kinematics(ref, db)
    for leg in LEGS:
        site = _id(model, mujoco.mjtObj.mjOBJ_SITE, f"{leg}_foot")
        geom_ref = _id(ref, mujoco.mjtObj.mjOBJ_GEOM, leg)
        np.testing.assert_allclose(da.site_xpos[site], db.geom_xpos[geom_ref], atol=1e-3, err_msg=leg)
        assert np.linalg.norm(da.site_xpos[site] - db.geom_xpos[geom_ref]) < 1e-3
