"""Stage-1 demonstrations packed into flat device arrays, and batches gathered from them inside
a jitted program (the on-device twin of :class:`jaxemg.policy.dataset.DemoDataset`).

:func:`pack` concatenates every episode's steps into one sample axis N (one sample per control
step, as DemoDataset): ``images`` stay uint8 (N, H, W, 3) so that ~100k 48x64 frames take ~1 GB
of GPU memory, and each sample keeps its episode's first and one-past-last sample index.
:func:`gather` then builds the same :class:`~jaxemg.policy.train.Batch` as
``DemoDataset.samples`` (F most recent frames, the first repeated before the episode's start;
the action chunk, the last action repeated past the end and masked) from an index vector with
array indexing only, so a whole training loop can run in one ``lax.scan`` on the device.
Stage 2 packs the cue arrays too (``pack(..., cues="oracle" | "field")``): the oracle's raw
masks stay uint8 and their float fields are built in the gather (as
:func:`jaxemg.sim.oracle_cues.cue_fields` does on the host), the Gaussian field's float fields
are packed as they are.
The training image augmentation (random shifts) is :func:`jaxemg.policy.augment.random_shift`.
"""
from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxemg.grounding.cues import Cues
from jaxemg.policy.config import PolicyConfig
from jaxemg.policy.dataset import CUE_FIELDS, CUE_SOURCES, FIELD_ARRAYS, check_cue_arrays, check_episodes, \
    cue_arrays, instruction_vector
from jaxemg.policy.model import Observation
from jaxemg.policy.train import Batch
from jaxemg.sim.oracle_cues import CLASS_COLOURS


@struct.dataclass
class DeviceDemos:
    """Every step of a list of episodes on one sample axis N (module docstring).

    ``images`` (N, H, W, 3) uint8 wrist RGB; ``proprio`` (N, P) and ``actions`` (N, A) float32
    raw (rad, gripper in [0, 1]); ``start`` / ``end`` (N,) int32 first and one-past-last sample
    of the sample's episode; ``instruction`` (N, E) float32 the episode's text embedding;
    ``cues`` None (stage 1) or the stage-2 cue arrays by name: the oracle's ``target_mask`` /
    ``object_mask`` (N, H, W) uint8, ``class_map`` (N, H, W) int, ``target_pose`` (N, 4), or the
    Gaussian field's ``field_*`` arrays (:data:`jaxemg.policy.dataset.FIELD_ARRAYS`).
    """

    images: jax.Array
    proprio: jax.Array
    actions: jax.Array
    start: jax.Array
    end: jax.Array
    instruction: jax.Array
    cues: Any = None

    @property
    def size(self) -> int:
        return int(self.actions.shape[0])


def pack(cfg: PolicyConfig, episodes: list[dict], cues: str | None = None) -> DeviceDemos:
    """Numpy :class:`DeviceDemos` of ``episodes`` (dicts as :func:`jaxemg.sim.demos.load_episode`
    returns: images uint8 (T, H, W, 3) at ``cfg.obs.image_size``, proprio, actions,
    instruction_embedding or meta["instruction"]; with ``cues`` the arrays of that cue source).
    ``jax.device_put`` it to train."""
    if cues is not None and cues not in CUE_SOURCES:
        raise ValueError(f"cues: expected None or one of {CUE_SOURCES}, got {cues!r}")
    keys = () if cues is None else cue_arrays(cues)
    if cues is not None:
        check_cue_arrays(episodes, cues)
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
                       start=rep(starts), end=rep(ends), instruction=np.repeat(inst, lengths, axis=0),
                       cues={k: np.concatenate([ep[k] for ep in episodes]) for k in keys} if keys else None)


def cue_batch(demos: DeviceDemos, idx: jax.Array) -> Cues:
    """The stage-2 :class:`~jaxemg.grounding.cues.Cues` of sample indices ``idx`` (B,): equal to
    ``DemoDataset.samples(idx).cues`` (oracle: :func:`jaxemg.sim.oracle_cues.cue_fields` in jnp)."""
    raw = {k: v[idx] for k, v in demos.cues.items()}
    if "class_map" not in raw:
        return Cues(**{k: raw[a].astype(jnp.float32) for k, a in zip(CUE_FIELDS, FIELD_ARRAYS)})
    cm = raw["class_map"]
    return Cues(heatmap=raw["target_mask"].astype(jnp.float32), occupancy=raw["object_mask"].astype(jnp.float32),
                pca=jnp.asarray(CLASS_COLOURS)[jnp.minimum(cm, len(CLASS_COLOURS) - 1)],
                alpha=(cm > 0).astype(jnp.float32), pose=raw["target_pose"].astype(jnp.float32))


def gather(cfg: PolicyConfig, demos: DeviceDemos, idx: jax.Array) -> Batch:
    """The Batch of sample indices ``idx`` (B,) int: equal to ``DemoDataset.samples(idx)`` of the
    same episodes (images as float32 in [0, 1]; the cues where ``demos`` holds them)."""
    F, T = cfg.obs.frames, cfg.expert.chunk
    idx = jnp.asarray(idx, jnp.int32)
    start, end = demos.start[idx], demos.end[idx]
    frames = jnp.maximum(idx[:, None] + jnp.arange(-F + 1, 1)[None], start[:, None])        # (B, F)
    steps = idx[:, None] + jnp.arange(T)[None]                                               # (B, T)
    obs = Observation(images=demos.images[frames].astype(jnp.float32) / 255.0,
                      proprio=demos.proprio[idx], instruction=demos.instruction[idx])
    return Batch(obs=obs, actions=demos.actions[jnp.minimum(steps, end[:, None] - 1)],
                 cues=None if demos.cues is None else cue_batch(demos, idx),
                 mask=(steps < end[:, None]).astype(jnp.float32))
