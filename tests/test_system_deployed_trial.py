"""The manipulation stage under the deployed step (jaxemg.system.deployed_trial): in a mobile scene
with the base settled by the rule switch, a tiny stage-2 VLA (random weights, actions within a few
cm of the start pose) runs through one jitted step per 50 Hz tick. Its arm follows the chunk the
trial actor samples from the same first observation and key, action floor(tick * 0.6) at each
tick, a new chunk every 14 ticks; and the whole trial agrees with the host loop (the trial at
30 Hz, the numpy posture driver inside each step) on where the arm and the base end up. The whole
system loop with the deployed step: tests/test_system_loop.py (it reuses that file's grounding)."""
import mujoco
import numpy as np
import pytest

from vla_helpers import random_stage2_actor
from jaxemg.sim.expert import gripper_opening
from jaxemg.sim.mobile_scene import MobileSceneConfig, build_mobile_scene
from jaxemg.sim.render import OffscreenRenderer
from jaxemg.system.deployed_trial import run_deployed
from jaxemg.sim.tasks import HOME_Q
from jaxemg.system.mobile_expert import settle_base
from jaxemg.system.posture_driver import PostureExport
from jaxemg.trials import rollout as R
from jaxemg.trials.static_cues import StaticOracleCueSource

pytestmark = pytest.mark.slow
TASK, SEED = "banana_to_bowl", 2          # a tuning seed
BUDGET = 0.6                              # s: 30 posture ticks, 18 VLA steps


@pytest.fixture(scope="module")
def actor(tmp_path_factory):
    """A stage-2 CheckpointActor of random weights whose actions stay within ~3 cm / 0.03 rad of
    HOME_Q (tests/vla_helpers.py; 16 x 16 images)."""
    return random_stage2_actor(tmp_path_factory.mktemp("vla"))


def _settled(export):
    ms = build_mobile_scene(TASK, SEED, MobileSceneConfig())
    d = mujoco.MjData(ms.model)
    ms.reset(d)
    here, hold = settle_base(ms, d, export, settle=0.5)
    return ms, d, here, hold


@pytest.fixture(scope="module")
def rule(export_dir):
    return PostureExport.load(export_dir, "rule_switch")


def test_the_arm_runs_the_actor_s_chunks_at_their_times(actor, rule):
    ms, d, here, hold = _settled(rule)
    src = StaticOracleCueSource(here, d, d.qpos[here.arm_qpos].copy(), actor.image_size)
    # the reference: the trial actor's first chunk from the same first observation (the state now)
    with OffscreenRenderer(ms.model, actor.image_size[1], actor.image_size[0], False) as r:
        img = r.render(d, here.wrist_camera)
    q0 = d.qpos[here.arm_qpos].copy()
    actor.seed = SEED
    actor.reset(here)
    obs = {"images": np.stack([img] * actor.frames), "cues": src.render(q0, 0),
           "proprio": np.r_[q0, gripper_opening(here, d)].astype(np.float32)}
    chunk0 = actor.act(obs)
    res, info = run_deployed(actor, ms, here, d, SEED, hold, R.RolloutConfig(time_budget=BUDGET), src, record=True)
    assert info["ticks"] == res.steps == 30 and res.seconds == pytest.approx(BUDGET)
    assert np.flatnonzero(info["new_chunk"]).tolist() == [0, 14, 28] and res.chunks == 3
    for t in range(14):
        j = int(np.floor(t * 0.6 + 1e-6))
        np.testing.assert_allclose(info["arm"][t], chunk0[j, :6], atol=1e-5, err_msg=f"tick {t}")
        assert info["gripper"][t] == pytest.approx(chunk0[j, 6], abs=1e-5)
    assert np.abs(info["arm"] - np.asarray(HOME_Q)).max() < 0.06         # the actions stay near home
    assert not info["fell"] and np.isfinite(info["step_ms"]) and np.isfinite(info["chunk_ms"])
    with pytest.raises(ValueError, match="needs the grounded cue_source"):
        run_deployed(actor, ms, here, d, SEED, hold, R.RolloutConfig(time_budget=BUDGET), None)


def test_the_deployed_trial_ends_where_the_host_loop_does(actor, rule):
    ms, d, here, hold = _settled(rule)
    src = StaticOracleCueSource(here, d, d.qpos[here.arm_qpos].copy(), actor.image_size)
    cfg = R.RolloutConfig(time_budget=BUDGET)
    host, _ = R.run_in_scene(actor, here, d, SEED, cfg, step_fn=hold, cue_source=src)
    ms2, d2, here2, hold2 = _settled(rule)
    np.testing.assert_array_equal(d2.qpos, _settled(rule)[1].qpos)        # the settle is deterministic
    dep, info = run_deployed(actor, ms2, here2, d2, SEED, hold2, cfg, src)
    assert host.seconds == pytest.approx(dep.seconds, abs=0.02) and not hold.fell and not info["fell"]
    assert d.time == pytest.approx(d2.time, abs=1e-9)                     # 18 x 20 = 30 x 12 physics steps
    # the same chunks, executed up to a tick (20 ms) later: the arm and the base end close (measured:
    # arm 0.002 rad apart after moving 0.026 rad, base 0.06 mm)
    arm = here.arm_qpos
    assert np.abs(d.qpos[arm] - d2.qpos[arm]).max() < 0.005
    assert np.abs(d.qpos[arm] - _settled(rule)[1].qpos[arm]).max() > 0.015     # the arm did move
    assert np.hypot(*(ms.base_pose(d)[:2] - ms2.base_pose(d2)[:2])) < 0.002
    assert abs(ms.base_pose(d)[2] - ms2.base_pose(d2)[2]) < 0.005            # yaw, rad
