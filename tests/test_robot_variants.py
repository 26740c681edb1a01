"""Held-out robot variants (jaxemg.posture.robot_variants, jaxemg.posture.variant_eval): each
variant edits exactly the model fields it names, lies outside the training randomization, and
`evaluate.py --robot-variants` runs the run's protocol on them: the nominal variant reproduces
the plain evaluation episode for episode, a variant's physics really differ."""
import dataclasses
import json

import mujoco
import numpy as np
import pytest

from cli_helpers import evaluate_main
from jaxemg.posture import robot_variants as RV
from jaxemg.posture.config import RandomizationConfig
from jaxemg.posture.model_info import model_info
from jaxemg.posture.task_configs import posture_task, stance_task
from jaxemg.robot import builder

PRIORITY = {"geom_priority"}       # foot-contact edits give the feet priority 2 (the floor has 1)
ATTRS = {"leg_damping": {"dof_damping"}, "leg_armature": {"dof_armature"}, "leg_frictionloss": {"dof_frictionloss"},
         "foot_solref": {"geom_solref"} | PRIORITY, "foot_solimp": {"geom_solimp"} | PRIORITY,
         "foot_condim": {"geom_condim"} | PRIORITY,
         "foot_margin": {"geom_margin"}, "foot_friction": {"geom_friction", "geom_priority"},
         "foot_radius": {"geom_size", "geom_rbound"}, "force_scale": {"actuator_gainprm", "actuator_biasprm",
                                                                      "actuator_forcerange"},
         "kp": {"actuator_gainprm", "actuator_biasprm"}, "kd": {"actuator_biasprm"},
         "payload_mass": {"body_mass", "body_ipos"}, "base_com_shift": {"body_ipos"}}


_NAMES = []


def _arrays(m):
    """{name: copy} of every array field of an MjModel (names found once)."""
    if not _NAMES:
        for a in dir(m):
            if not a.startswith("_") and isinstance(getattr(m, a, None), np.ndarray):
                _NAMES.append(a)
    return {a: getattr(m, a).copy() for a in _NAMES}


@pytest.fixture(scope="module")
def model():
    return builder.build_model()


def test_each_variant_edits_exactly_what_it_names(model):
    before = _arrays(model)
    feet = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in RV.FEET]
    for v in RV.VARIANTS.values():
        m = RV.apply(v, model)
        after = _arrays(m)
        changed = {a for a in before if not np.array_equal(before[a], after[a])}
        want = set().union(*(ATTRS[f] for f in v.edits())) if v.edits() else set()
        assert changed == want, (v.name, changed ^ want)
        if v.leg_damping is not None:
            assert np.all(m.dof_damping[6:18] == v.leg_damping) and np.array_equal(m.dof_damping[:6], before["dof_damping"][:6])
        if v.foot_solimp is not None:
            np.testing.assert_allclose(m.geom_solimp[feet], np.broadcast_to(v.foot_solimp, (4, 5)))
            floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
            assert np.all(m.geom_priority[feet] == 2) and m.geom_priority[floor] == 1
            np.testing.assert_array_equal(m.geom_friction[feet], np.broadcast_to(
                v.foot_friction if v.foot_friction is not None else before["geom_friction"][floor], (4, 3)))
        if v.kp is not None:
            s = v.force_scale or 1.0
            assert np.allclose(m.actuator_gainprm[:12, 0], v.kp * s) and np.allclose(-m.actuator_biasprm[:12, 2], v.kd * s)
            assert np.array_equal(m.actuator_gainprm[12:], before["actuator_gainprm"][12:])   # the arm's untouched
        if v.payload_mass:
            assert m.body_mass.sum() == pytest.approx(before["body_mass"].sum() + v.payload_mass)
    for a, x in _arrays(model).items():            # the input model is not changed
        assert np.array_equal(x, before[a]), a


def test_variants_lie_outside_the_training_randomization(model):
    for task in (posture_task, stance_task):       # what both configs train on
        for v in RV.VARIANTS.values():
            out = RV.beyond_training(v, model, task().randomization)
            assert out == ([] if v.name == "nominal" else list(v.edits())), (task.__name__, v.name)
    dr = RandomizationConfig()
    assert RV.beyond_training(RV.RobotVariant("inside", leg_damping=0.15, kp=42.0, payload_mass=0.5), model, dr) == []
    assert RV.beyond_training(RV.RobotVariant("com", payload_mass=0.5, payload_com=(0.05, 0, 0)), model, dr) == \
        ["payload_mass"]
    # foot contacts against the floor's randomized solref time constant and solimp dmin / width
    wide = dataclasses.replace(dr, contact_time_scale=(0.75, 2.0), contact_dmin_scale=(0.05, 1.0),
                               contact_width_scale=(1.0, 20.0))
    soft = RV.RobotVariant("soft", foot_solref=(0.03, 1.0), foot_solimp=(0.45, 0.95, 0.01, 0.5, 2.0))
    assert RV.beyond_training(soft, model, wide) == [] and RV.beyond_training(soft, model, dr) == ["foot_solref", "foot_solimp"]
    assert RV.beyond_training(RV.VARIANTS["contact_menagerie"], model, wide) == list(RV.VARIANTS["contact_menagerie"].edits())
    assert RV.beyond_training(dataclasses.replace(soft, foot_solimp=(0.45, 0.99, 0.01, 0.5, 2.0)), model, wide) == \
        ["foot_solimp"]                             # dmax is not randomized


def test_a_variant_fixes_the_randomization_of_what_it_edits(model):
    dr = dataclasses.replace(RandomizationConfig(), damping_scale=(0.5, 10.0), log_uniform=("damping_scale",),
                             contact_dmin_scale=(0.05, 1.0), contact_width_scale=(1.0, 20.0))
    c = RV.fixed_randomization(RV.VARIANTS["combined"], dr, model)
    assert (c.damping_scale, c.armature_scale, c.kp_scale, c.kd_scale, c.motor_strength) == ((1.0, 1.0),) * 5
    assert c.payload_mass == (0.0, 0.0) and c.contact_dmin_scale == c.contact_width_scale == (1.0, 1.0)
    f = float(model.geom_friction[model_info(model).floor_geom, 0])
    assert c.floor_friction == (f, f) and dr.floor_friction != (f, f)
    # what no variant edit fixes stays randomized
    assert (c.mass_scale, c.push_velocity, c.max_latency, c.obs_noise_scale) == \
        (dr.mass_scale, dr.push_velocity, dr.max_latency, dr.obs_noise_scale)
    d = RV.fixed_randomization(RV.VARIANTS["damping_menagerie"], dr, model)
    assert d.damping_scale == (1.0, 1.0) and d.kp_scale == dr.kp_scale and d.contact_dmin_scale == (0.05, 1.0)
    assert RV.fixed_randomization(RV.VARIANTS["nominal"], dr, model) == dr
    c.validate()


def test_variant_names_resolve_or_fail_in_one_line():
    assert [v.name for v in RV.resolve("all")] == list(RV.VARIANTS)
    assert [v.name for v in RV.resolve(" nominal, combined ")] == ["nominal", "combined"]
    with pytest.raises(ValueError, match="unknown robot variant 'damping'; known: nominal, damping_menagerie"):
        RV.resolve("nominal,damping")
    with pytest.raises(ValueError, match="no robot variant named"):
        RV.resolve(" , ")


@pytest.mark.slow
def test_evaluate_on_variants_nominal_reproduces_the_plain_evaluation(tiny_posture_run, tmp_path, capsys):
    from jaxemg.posture import evaluation as E
    from jaxemg.posture import policy_loading as PL

    _, _, run_dir, _ = tiny_posture_run
    args = ["--episodes", "3", "--window", "0.4"]
    assert evaluate_main()([run_dir, "--robot-variants", "nominal,damping_menagerie", "--out", str(tmp_path), *args]) == 0
    blob = json.loads((tmp_path / "variants.json").read_text())
    assert (tmp_path / "variants.md").read_text().count("| damping_menagerie |") == 3
    assert [(r["variant"], r["setting"]) for r in blob["rows"]][:3] == [("nominal", s.name) for s in E.EvalConfig().settings]
    assert blob["variants"]["damping_menagerie"]["beyond_training"] == ["leg_damping"]
    # the nominal variant = the plain evaluation of the run, episode for episode
    _, _, env, policy, _, _ = PL.load_run(run_dir)
    ref, _ = E.evaluate(env, policy, E.EvalConfig(episodes=3, window=0.4))
    nom = blob["variants"]["nominal"]["results"]
    for m in ref:
        for s in ref[m]:
            assert nom[m][s]["per_episode"] == ref[m][s]["per_episode"], (m, s)
            assert nom[m][s]["height_error_m"]["mean"] == pytest.approx(ref[m][s]["height_error_m"]["mean"], rel=1e-6)
    # 20x leg damping changes the episodes' physics
    dmp = blob["variants"]["damping_menagerie"]["results"]
    assert any(dmp[m][s]["height_error_m"]["mean"] != pytest.approx(nom[m][s]["height_error_m"]["mean"], rel=1e-4)
               for m in nom for s in nom[m])
    capsys.readouterr()
    assert evaluate_main()([run_dir, "--robot-variants", "nominal,dampin", "--out", str(tmp_path / "bad"), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown robot variant 'dampin'" in err[0] and not (tmp_path / "bad").exists()
