"""Demonstration episodes -> fixed-shape training samples of the diffusion policy.

One sample per control step t of every episode (the format of :mod:`jaxemg.sim.demos`):

  observation  images (F, H, W, 3) float32 in [0, 1]: the F (= ``obs.frames``, 2) most recent
               wrist frames t-F+1 .. t, oldest first; before the episode's start the first
               frame is repeated. proprio (7,) raw at t. instruction (E,): the episode's
               ``instruction_embedding`` when its width is ``obs.instruction_dim``, else
               recomputed at that width from the instruction text (same oracle table).
  actions      (T, 7) raw, the chunk a_t .. a_{t+T-1} (T = ``expert.chunk``, 15). Past the
               episode's end the last action is repeated (the robot holds its final command)
               and ``mask`` (T,) is 0 there, 1 on real steps: the loss
               (jaxemg.policy.train.diffusion_loss) averages over real steps only.
  cues         (stage 2) the ground-truth stand-in for the grounding cues, from the demo's
               ``target_mask`` / ``object_mask`` / ``class_map`` / ``target_pose``
               (recorded with ``jaxemg.sim.expert.ScriptedExpertConfig(record_cues=True)``) at step t:
                 H_t heatmap   = the current pick object's wrist-camera mask (0/1)
                 O_t occupancy = every other task object's and the container's mask (0/1)
                 P_t pca       = a fixed colour per object class (sim_cues.CLASS_COLOURS), 0 elsewhere
                 alpha         = any task object or container (0/1)
                 r_t pose      = [pick object centre in the base footprint frame (m), h = 0]
               (jaxemg.sim.oracle_cues computes them; the closed-loop trials of
               jaxemg.trials.rollout give the policy the same fields at test time. The
               Gaussian-field cues, jaxemg.grounding.cues.render_cues, are not used in
               training or trials yet.)

Images must already be at ``obs.image_size`` (generate the demos at that size). Samples are
gathered lazily from per-episode arrays (no copy of the frames per sample). Normaliser: the
min-max statistics of every recorded action and proprio vector (:func:`fit_stats`).
Batches (:meth:`DemoDataset.batch`): step ``s`` of seed ``seed`` draws ``batch`` distinct
sample indices with ``np.random.default_rng([seed, s])`` (reproducible and resumable per step).
"""
from __future__ import annotations

import dataclasses
import pathlib

import jax.numpy as jnp
import numpy as np

from jaxemg.grounding.cues import Cues
from jaxemg.sim import demos as DM
from jaxemg.policy import normalizer as N
from jaxemg.policy.config import PolicyConfig
from jaxemg.sim import oracle_cues as SC
from jaxemg.policy.model import Observation, PolicyStats
from jaxemg.policy.train import Batch

CUE_ARRAYS = ("target_mask", "object_mask", "class_map", "target_pose")
CUE_SOURCES = ("oracle", "field")
"""Stage-2 cues of a demo: "oracle" (computed from CUE_ARRAYS, the ground truth) or "field" (the
FIELD_ARRAYS rendered from a Gaussian field fitted on the demo's scene, jaxemg.trials.field_cues)."""
CUE_FIELDS = ("heatmap", "occupancy", "pca", "alpha", "pose")
"""The cue fields of a stage-2 sample (jaxemg.grounding.cues.Cues)."""
FIELD_ARRAYS = tuple(f"field_{k}" for k in CUE_FIELDS)

CLASS_COLOURS = SC.CLASS_COLOURS


def load_demos(root: str | pathlib.Path, tasks: tuple[str, ...] | None = None,
               per_task: int | None = None) -> list[dict]:
    """Episodes under ``root/<task>/*.npz`` (sorted by file name), the first ``per_task`` of
    each task in ``tasks`` (default: every task directory)."""
    root = pathlib.Path(root)
    names = tasks or tuple(sorted(p.name for p in root.iterdir() if p.is_dir()))
    out = []
    for t in names:
        files = sorted((root / t).glob("*.npz"))
        if not files:
            raise FileNotFoundError(f"no demos of task {t!r} under {root / t}")
        if per_task is not None:
            if len(files) < per_task:
                raise FileNotFoundError(f"{root / t}: {len(files)} demos, {per_task} wanted")
            files = files[:per_task]
        out.extend(DM.load_episode(f) for f in files)
    return out


def fit_pose_stats(episodes: list[dict], key: str = "target_pose") -> N.MinMaxStats:
    """Min-max statistics (pose_dim,) of every recorded r_t of ``episodes`` (the stage-2 pose
    normaliser, PolicyStats.pose): ``key`` "target_pose" (ground truth) or "field_pose"."""
    missing = [i for i, e in enumerate(episodes) if key not in e]
    if missing:
        raise ValueError(f"episodes {missing[:5]}: no {key} (demos recorded without cues / without field cues)")
    return N.fit(np.concatenate([np.asarray(e[key], np.float32) for e in episodes]))


def fit_stats(episodes: list[dict]) -> PolicyStats:
    """Min-max statistics of all actions and proprio vectors of ``episodes``."""
    return PolicyStats(action=N.fit(np.concatenate([e["actions"] for e in episodes])),
                       proprio=N.fit(np.concatenate([e["proprio"] for e in episodes])))


def instruction_vector(ep: dict, dim: int) -> np.ndarray:
    """(dim,) float32 text embedding of episode ``ep``: its ``instruction_embedding`` when that has
    width ``dim``, else recomputed at that width from ``meta["instruction"]`` (same oracle table)."""
    emb = np.asarray(ep.get("instruction_embedding", np.zeros(0)), np.float32)
    return emb if emb.shape == (dim,) else DM.instruction_embedding(ep["meta"]["instruction"], dim)


def check_episodes(cfg: PolicyConfig, episodes: list[dict]) -> None:
    """ValueError naming the first episode whose images are not at ``cfg.obs.image_size`` or whose
    actions / proprio do not match the config's sizes (or for no episodes at all)."""
    if not episodes:
        raise ValueError("no episodes")
    h, w = cfg.obs.image_size
    for i, ep in enumerate(episodes):
        shape = tuple(ep["images"].shape[1:3])
        if shape != (h, w):
            raise ValueError(f"episode {i} ({ep['meta'].get('task')}, seed {ep['meta'].get('seed')}): images "
                             f"{shape}, the policy config wants obs.image_size {(h, w)} (generate the demos "
                             "at that size)")
        if ep["actions"].shape[1] != cfg.expert.action_dim or ep["proprio"].shape[1] != cfg.obs.proprio_dim:
            raise ValueError(f"episode {i}: actions {ep['actions'].shape} / proprio {ep['proprio'].shape} do not "
                             f"match action_dim {cfg.expert.action_dim} / proprio_dim {cfg.obs.proprio_dim}")


def cue_arrays(cues: str) -> tuple[str, ...]:
    """The episode arrays stage 2 reads for cue source ``cues``: :data:`CUE_ARRAYS` for "oracle",
    :data:`FIELD_ARRAYS` for "field"."""
    return CUE_ARRAYS if cues == "oracle" else FIELD_ARRAYS


def check_cue_arrays(episodes: list[dict], cues: str) -> None:
    """ValueError naming the first episode without the stage-2 arrays of cue source ``cues``
    (:func:`cue_arrays`) and how to make them."""
    for i, ep in enumerate(episodes):
        if all(k in ep for k in cue_arrays(cues)):
            continue
        if cues == "oracle":
            raise ValueError(f"episode {i}: stage 2 needs the cue arrays {CUE_ARRAYS} (demos recorded with "
                             "ScriptedExpertConfig(record_cues=True))")
        if cues == "field":
            raise ValueError(f"episode {i} ({ep['meta'].get('task')}, seed {ep['meta'].get('seed')}): no "
                             "Gaussian-field cues (python -m jaxemg.trials.field_cues DEMOS_DIR adds them)")


@dataclasses.dataclass
class DemoDataset:
    """Samples of a list of episodes (module docstring); ``index`` (N, 2) = (episode, t)."""

    cfg: PolicyConfig
    episodes: list[dict]
    semantic: bool
    index: np.ndarray
    instructions: list[np.ndarray]
    cues: str = "oracle"
    _flat: dict | None = dataclasses.field(default=None, repr=False, compare=False)

    @classmethod
    def build(cls, cfg: PolicyConfig, episodes: list[dict], semantic: bool = False,
              cues: str = "oracle") -> "DemoDataset":
        """``cues``: the stage-2 cue source (:data:`CUE_SOURCES`)."""
        if cues not in CUE_SOURCES:
            raise ValueError(f"cues: expected one of {CUE_SOURCES}, got {cues!r}")
        check_episodes(cfg, episodes)
        if semantic:
            check_cue_arrays(episodes, cues)
        index = np.concatenate([np.stack([np.full(len(e["actions"]), i), np.arange(len(e["actions"]))], 1)
                                for i, e in enumerate(episodes)]).astype(np.int64)
        inst = [instruction_vector(e, cfg.obs.instruction_dim) for e in episodes]
        return cls(cfg, episodes, semantic, index, inst, cues)

    def __len__(self) -> int:
        return len(self.index)

    def _packed(self) -> dict[str, np.ndarray]:
        """Every episode's per-step arrays on one sample axis N (index order), built once: images,
        proprio, actions, the semantic arrays of the cue source, and each sample's episode start /
        end sample and episode number."""
        if self._flat is None:
            eps = self.episodes
            lengths = np.array([len(e["actions"]) for e in eps])
            ends = np.cumsum(lengths)
            keys = ("images", "proprio", "actions") + (cue_arrays(self.cues) if self.semantic else ())
            flat = {k: np.concatenate([e[k][:n] for e, n in zip(eps, lengths)]) for k in keys}
            flat["start"], flat["end"] = np.repeat(ends - lengths, lengths), np.repeat(ends, lengths)
            flat["episode"] = np.repeat(np.arange(len(eps)), lengths)
            self._flat = flat
        return self._flat

    def samples(self, idx) -> Batch:
        """The Batch of sample indices ``idx`` (numpy -> jnp arrays): for each sample the F most
        recent frames (the episode's first repeated before its start), the action chunk (the last
        action repeated past the episode's end, masked) and, in stage 2, the cue fields."""
        cfg, flat = self.cfg, self._packed()
        F, T = cfg.obs.frames, cfg.expert.chunk
        idx = np.asarray(idx, np.int64)
        start, end = flat["start"][idx], flat["end"][idx]
        frames = np.maximum(idx[:, None] + np.arange(-F + 1, 1)[None], start[:, None])      # (B, F)
        steps = idx[:, None] + np.arange(T)[None]                                            # (B, T)
        obs = Observation(images=jnp.asarray(flat["images"][frames], jnp.float32) / 255.0,
                          proprio=jnp.asarray(flat["proprio"][idx], jnp.float32),
                          instruction=jnp.asarray(np.stack([self.instructions[e] for e in flat["episode"][idx]]),
                                                  jnp.float32))
        cues = None
        if self.semantic:
            if self.cues == "field":
                fields = {k: flat[a][idx].astype(np.float32) for k, a in zip(CUE_FIELDS, FIELD_ARRAYS)}
            else:
                fields = SC.cue_fields(*(flat[k][idx] for k in CUE_ARRAYS))
            cues = Cues(**{k: jnp.asarray(v) for k, v in fields.items()})
        return Batch(obs=obs, actions=jnp.asarray(flat["actions"][np.minimum(steps, end[:, None] - 1)], jnp.float32),
                     cues=cues, mask=jnp.asarray(steps < end[:, None], jnp.float32))

    def batch_indices(self, batch: int, seed: int, step: int) -> np.ndarray:
        """Step ``step``'s sample indices: ``batch`` distinct ones (with replacement only if
        the dataset is smaller than a batch)."""
        rng = np.random.default_rng([int(seed), int(step)])
        return rng.choice(len(self), size=batch, replace=len(self) < batch)

    def batch(self, batch: int, seed: int, step: int) -> Batch:
        return self.samples(self.batch_indices(batch, seed, step))
