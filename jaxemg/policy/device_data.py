"""Stage-1 demonstrations packed into flat device arrays, and batches gathered from them inside
a jitted program (the on-device twin of :class:`jaxemg.policy.dataset.DemoDataset`).

:func:`pack` concatenates every episode's steps into one sample axis N (one sample per control
step, as DemoDataset): ``images`` stay uint8 (N, H, W, 3) so that ~100k 48x64 frames take ~1 GB
of GPU memory, and each sample keeps its episode's first and one-past-last sample index.
:func:`gather` then builds the same :class:`~jaxemg.policy.train.Batch` as
``DemoDataset.samples`` (F most recent frames, the first repeated before the episode's start;
the action chunk, the last action repeated past the end and masked) from an index vector with
array indexing only, so a whole training loop can run in one ``lax.scan`` on the device.
The training image augmentation (random shifts) is :func:`jaxemg.policy.augment.random_shift`.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxemg.policy.config import PolicyConfig
from jaxemg.policy.dataset import check_episodes, instruction_vector
from jaxemg.policy.model import Observation
from jaxemg.policy.train import Batch


@struct.dataclass
class DeviceDemos:
    """Every step of a list of episodes on one sample axis N (module docstring).

    ``images`` (N, H, W, 3) uint8 wrist RGB; ``proprio`` (N, P) and ``actions`` (N, A) float32
    raw (rad, gripper in [0, 1]); ``start`` / ``end`` (N,) int32 first and one-past-last sample
    of the sample's episode; ``instruction`` (N, E) float32 the episode's text embedding.
    """

    images: jax.Array
    proprio: jax.Array
    actions: jax.Array
    start: jax.Array
    end: jax.Array
    instruction: jax.Array

    @property
    def size(self) -> int:
        return int(self.actions.shape[0])


def pack(cfg: PolicyConfig, episodes: list[dict]) -> DeviceDemos:
    """Numpy :class:`DeviceDemos` of ``episodes`` (dicts as :func:`jaxemg.sim.demos.load_episode`
    returns: images uint8 (T, H, W, 3) at ``cfg.obs.image_size``, proprio, actions,
    instruction_embedding or meta["instruction"]). ``jax.device_put`` it to train."""
    check_episodes(cfg, episodes)
    for i, ep in enumerate(episodes):
        if ep["images"].dtype != np.uint8 or ep["images"].shape[-1] != 3:
            raise ValueError(f"episode {i}: images {ep['images'].dtype} {ep['images'].shape[1:]}, expected uint8 RGB")
    lengths = np.array([len(ep["actions"]) for ep in episodes])
    ends = np.cumsum(lengths)
    starts = ends - lengths
    rep = lambda v: np.repeat(v, lengths).astype(np.int32)           # noqa: E731
    inst = np.stack([instruction_vector(ep, cfg.obs.instruction_dim) for ep in episodes])
    return DeviceDemos(images=np.concatenate([ep["images"] for ep in episodes]),
                       proprio=np.concatenate([ep["proprio"] for ep in episodes]).astype(np.float32),
                       actions=np.concatenate([ep["actions"] for ep in episodes]).astype(np.float32),
                       start=rep(starts), end=rep(ends), instruction=np.repeat(inst, lengths, axis=0))


def gather(cfg: PolicyConfig, demos: DeviceDemos, idx: jax.Array) -> Batch:
    """The stage-1 Batch of sample indices ``idx`` (B,) int: equal to
    ``DemoDataset.samples(idx)`` of the same episodes (images as float32 in [0, 1])."""
    F, T = cfg.obs.frames, cfg.expert.chunk
    idx = jnp.asarray(idx, jnp.int32)
    start, end = demos.start[idx], demos.end[idx]
    frames = jnp.maximum(idx[:, None] + jnp.arange(-F + 1, 1)[None], start[:, None])        # (B, F)
    steps = idx[:, None] + jnp.arange(T)[None]                                               # (B, T)
    obs = Observation(images=demos.images[frames].astype(jnp.float32) / 255.0,
                      proprio=demos.proprio[idx], instruction=demos.instruction[idx])
    return Batch(obs=obs, actions=demos.actions[jnp.minimum(steps, end[:, None] - 1)],
                 mask=(steps < end[:, None]).astype(jnp.float32))
