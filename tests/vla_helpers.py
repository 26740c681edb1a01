"""A stage-2 VLA run of random weights for the deployed-step tests (tests/test_system_deployed_trial.py,
tests/test_system_loop.py): no training, seconds to write."""
from __future__ import annotations

import dataclasses

import jax
import numpy as np

from jaxemg.policy import checkpoint as PC
from jaxemg.policy import model as M
from jaxemg.policy import normalizer as N
from jaxemg.policy.config import tiny_config
from jaxemg.sim.tasks import HOME_Q
from jaxemg.trials import rollout as R


def random_stage2_actor(run_dir, image_size: tuple[int, int] | None = None) -> R.CheckpointActor:
    """A stage-2 CheckpointActor (``tiny_config``, its images ``image_size``, default the config's)
    of random weights whose actions stay within ~3 cm / 0.03 rad of HOME_Q (min-max action
    statistics of +-0.03 around it; the gripper open), saved to ``run_dir``."""
    cfg = tiny_config()
    if image_size is not None:
        cfg = dataclasses.replace(cfg, obs=dataclasses.replace(cfg.obs, image_size=tuple(image_size)))
    leaves, tree = jax.tree_util.tree_flatten(M.param_shapes(cfg, True))
    rng = np.random.default_rng(4)
    params = jax.tree_util.tree_unflatten(tree, [(0.3 * rng.standard_normal(s.shape)).astype(s.dtype) for s in leaves])
    centre = np.r_[HOME_Q, 1.0].astype(np.float32)
    stats = M.identity_stats(cfg)
    stats = M.PolicyStats(action=N.MinMaxStats(min=centre - 0.03, max=centre + 0.03, range_eps=stats.action.range_eps),
                          proprio=stats.proprio, pose=None)
    PC.save(run_dir, 0, cfg, 2, params, stats, {"step": 0})
    return R.CheckpointActor(str(run_dir))
