"""Reward terms of jaxemg.posture.rewards against numpy formulas (stance kernels, weighting,
zero-weight terms skipped)."""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from jaxemg.posture import rewards as R
from jaxemg.posture.config import RewardConfig, RewardScales


def _ctx(stance_err):
    z3, z12 = jnp.zeros(3), jnp.zeros(12)
    return R.RewardContext(
        reach_margin=jnp.zeros(()), base_height=jnp.asarray(0.3), mode_height=jnp.asarray(0.3),
        mode=jnp.asarray(0), rule_mode=jnp.asarray(0), stance_err=jnp.asarray(stance_err, jnp.float32),
        drift=jnp.zeros(2), gravity=z3, lin_vel=z3, ang_vel=z3, torque=z12, joint_vel=z12, joint_pos=z12,
        soft_lo=z12 - 1, soft_hi=z12 + 1, action=jnp.zeros(13), last_action=jnp.zeros(13),
        foot_contact=jnp.zeros(4), foot_vel=jnp.zeros((4, 3)), switched=jnp.zeros(()), fell=jnp.zeros(()),
        switch_logit=jnp.zeros(()), target_height=jnp.asarray(0.5), crouch_below=jnp.asarray(0.3))


def test_stance_kernels_match_numpy_and_the_fine_one_is_narrower():
    cfg = RewardConfig()
    for err in ([0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [0.06, -0.08, 0.15], [0.3, 0.2, -0.5]):
        d2, dpsi = err[0] ** 2 + err[1] ** 2, err[2]
        ref = np.exp(-d2 / cfg.stance_sigma ** 2) * np.exp(-dpsi ** 2 / cfg.yaw_sigma ** 2)
        ref_fine = np.exp(-d2 / cfg.stance_fine_sigma ** 2) * np.exp(-dpsi ** 2 / cfg.yaw_fine_sigma ** 2)
        np.testing.assert_allclose(float(R.stance(_ctx(err), cfg)), ref, rtol=1e-5)
        np.testing.assert_allclose(float(R.stance_fine(_ctx(err), cfg)), ref_fine, rtol=1e-4, atol=1e-7)
    # 5 cm vs 10 cm from the stance: the wide kernel barely tells them apart, the narrow one does
    wide = [float(R.stance(_ctx([d, 0, 0]), cfg)) for d in (0.05, 0.10)]
    fine = [float(R.stance_fine(_ctx([d, 0, 0]), cfg)) for d in (0.05, 0.10)]
    assert wide[0] - wide[1] < 0.15 and fine[0] - fine[1] > 0.3, (wide, fine)


def test_total_weights_terms_and_skips_zero_weights():
    scales = dataclasses.replace(RewardScales(), stance=2.0, stance_fine=1.5)
    cfg = RewardConfig(scales=scales)
    c = _ctx([0.04, 0.03, 0.1])
    r, parts = R.total(c, cfg, dt=0.02)
    assert "reward/stance_fine" in parts and "reward/residual" not in parts   # residual weight is 0
    np.testing.assert_allclose(float(parts["reward/stance_fine"]), 1.5 * float(R.stance_fine(c, cfg)) * 0.02, rtol=1e-6)
    np.testing.assert_allclose(float(r), sum(float(v) for v in parts.values()), rtol=1e-6)
    _, parts0 = R.total(c, RewardConfig(), dt=0.02)
    assert "reward/stance_fine" not in parts0


def test_settle_is_the_fine_kernel_times_a_speed_kernel():
    cfg = RewardConfig()
    for err, v in (([0.0, 0.0, 0.0], [0.0, 0.0, 0.0]), ([0.03, -0.02, 0.05], [0.1, 0.05, 0.0]),
                   ([0.0, 0.0, 0.0], [0.3, 0.0, 0.1])):
        c = _ctx(err).replace(lin_vel=jnp.asarray(v, jnp.float32))
        ref = (np.exp(-(err[0] ** 2 + err[1] ** 2) / cfg.stance_fine_sigma ** 2)
               * np.exp(-err[2] ** 2 / cfg.yaw_fine_sigma ** 2)
               * np.exp(-sum(x * x for x in v) / cfg.settle_sigma ** 2))
        np.testing.assert_allclose(float(R.settle(c, cfg)), ref, rtol=1e-4, atol=1e-7)
    still, moving = (float(R.settle(_ctx([0.0, 0.0, 0.0]).replace(lin_vel=jnp.asarray([s, 0.0, 0.0])), cfg))
                     for s in (0.05, 0.15))
    assert still > 0.75 and moving < 0.15  # at the stance: 5 cm/s vs the 15 cm/s success limit


def test_switch_margin_rewards_the_rule_side_and_is_off_near_the_threshold():
    cfg = RewardConfig()      # switch_margin 2.0 (logit), band 0.03 m around crouch_below 0.30 m
    def term(logit, z):
        rule = int(z < 0.3)
        c = _ctx([0.0, 0.0, 0.0]).replace(switch_logit=jnp.asarray(logit, jnp.float32),
                                          target_height=jnp.asarray(z, jnp.float32), rule_mode=jnp.asarray(rule))
        return float(R.switch_margin(c, cfg))
    # numpy reference: clip(side * logit / margin, -1, 1), 0 within the band
    for logit in (-5.0, -1.0, -0.2, 0.0, 0.5, 3.0):
        for z in (0.0, 0.1, 0.26, 0.28, 0.32, 0.35, 0.6, 0.75):
            side = 1.0 if z < 0.3 else -1.0
            ref = 0.0 if abs(z - 0.3) <= 0.03 else float(np.clip(side * logit / 2.0, -1, 1))
            assert abs(term(logit, z) - ref) < 1e-6, (logit, z)
    # a crouch logit of +0.5 for a 35 cm target (stand side) costs; -10 earns the cap
    assert term(0.5, 0.35) < 0 and term(-10.0, 0.35) == 1.0
