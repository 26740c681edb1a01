"""MJX and C MuJoCo agree on a short rollout of our model.

Scenario: 1 s (250 physics steps) holding the trimmed stand pose while the thigh targets
swing +-0.25 rad at 1.5 Hz and the arm yaw swings +-0.8 rad at 1 Hz; the base bobs over
about 6 cm with all four feet in contact. Measured on the CI CPU (jax 0.10.2, mujoco 4.0.1,
mujoco-mjx 3.17.0): max differences 6e-7 m in base height, 2e-6 m in base xy, 5e-6 rad in
leg joints; MJX runs in float32, so this is float32 round-off. The tolerances below are
about 50x that, tight enough to catch any modelling or option mismatch (e.g. a different
cone, solver iteration count, or contact parameter moves the base by millimetres).

The MJX side runs with full-precision float32 matmuls: on an H100 with JAX's default (TF32)
matmul precision the same rollout drifts by 5.4e-4 m in base position over the second, with
"highest" it passes these tolerances there too (measured 2026-12-14).
"""
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from jaxemg.robot import poses


@pytest.mark.slow
def test_mjx_matches_c_mujoco(model):
    m = model
    kid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "stand")
    T = 250
    t = np.arange(T) * m.opt.timestep
    ctrl = np.tile(m.key_ctrl[kid], (T, 1))
    ctrl[:, :12] = poses.trim_pd_targets(m, "stand")
    ctrl[:, 1:12:3] += 0.25 * np.sin(2 * np.pi * 1.5 * t)[:, None]
    ctrl[:, 12] += 0.8 * np.sin(2 * np.pi * 1.0 * t)
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, kid)
    d.qpos[2] += 0.003  # start 3 mm up: the first steps include touchdown
    q0, v0 = d.qpos.copy(), d.qvel.copy()
    qc = []
    for i in range(T):
        d.ctrl[:] = ctrl[i]
        mujoco.mj_step(m, d)
        qc.append(d.qpos.copy())
    qc = np.array(qc)
    assert qc[:, 2].max() - qc[:, 2].min() > 0.03  # the scenario really moves the base

    mx = mjx.put_model(m, impl="jax")
    dx = mjx.make_data(mx).replace(qpos=jnp.asarray(q0), qvel=jnp.asarray(v0))

    @jax.jit
    def roll(dx, ctrl):
        def body(d, c):
            d = mjx.step(mx, d.replace(ctrl=c))
            return d, d.qpos
        return jax.lax.scan(body, dx, ctrl)

    with jax.default_matmul_precision("highest"):
        _, qj = roll(dx, jnp.asarray(ctrl, jnp.float32))
    qj = np.asarray(qj)
    err = np.abs(qj - qc)
    assert err[:, 0:3].max() < 1e-4, f"base position differs by {err[:, 0:3].max():.2e} m"
    assert err[:, 3:7].max() < 1e-4, f"base orientation differs by {err[:, 3:7].max():.2e}"
    assert err[:, 7:19].max() < 3e-4, f"leg joints differ by {err[:, 7:19].max():.2e} rad"
    assert err[:, 19:25].max() < 3e-4, f"arm joints differ by {err[:, 19:25].max():.2e} rad"
