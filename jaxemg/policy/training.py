"""Two-stage training of the diffusion VLA policy (paper; issue 7 item 4).

* Stage 1 (``stage=1``): observation encoder + action expert, all parameters trained, no
  semantic token, on ``stage1_demos`` scripted demos per task over ``tasks`` (the stand-in for
  the pretrained prior). Normaliser: min-max of the stage-1 demos' actions and proprio.
* Stage 2 (``stage=2``, ``init_from=STAGE1_RUN_DIR``): :func:`jaxemg.policy.model.init_stage2`
  from the stage-1 checkpoint (Proj zero: the policy starts exactly as stage 1), the stage-1
  normaliser kept (plus a min-max normaliser of r_t fitted on the stage-2 demos,
  ``normalize_pose``), :func:`~jaxemg.policy.model.stage2_optimizer` training only the injector
  and the action head, on ``stage2_demos`` (paper: 10) demos per task with the cues of
  :mod:`jaxemg.policy.dataset`. The stage-1 checkpoint's expert / observation-encoder /
  diffusion config is used (the file's ``policy.injector`` applies); the resolved config is
  what config.json records.

Demos: read from ``demos_dir/<task>/*.npz`` (the first N files of each task), or, when
``demos_dir`` is empty, generated (seeded: ``demo_seed``, ``demo_seed + 1``, ... per task,
failures skipped; jaxemg.sim.demos.generate) into ``RUN_DIR/demos`` at the policy's image
size with the ground-truth cues recorded; stage 2 first reuses ``init_from/demos`` when it
holds enough demos of every task. Both stages with the same ``demo_seed`` use the
same seed stream, so stage 2's demos are the first ``stage2_demos`` of stage 1's.

Each step is one call of the jitted :func:`jaxemg.policy.train.make_train_step` on a batch
drawn with ``(seed, step)`` (dataset.py) and key ``fold_in(train_key, step)``.

``RUN_DIR`` layout (as the posture runs, jaxemg/rl/runner.py)::

  config.json        the resolved PolicyTrainConfig
  metrics.csv        step, loss, grad_norm, samples_per_s, seconds (every ``run.log_every`` steps)
  demos/             generated demos (when demos_dir is empty) + summary.json
  checkpoints/<s>/   params, normaliser stats, optimizer state, rng; meta: config (policy),
                     stage, step, train_config (jaxemg.policy.checkpoint)
"""
from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxemg import config as C
from jaxemg.config import require
from jaxemg.policy import checkpoint as PC
from jaxemg.policy import train_state
from jaxemg.sim import demos as DM
from jaxemg.policy import model as M
from jaxemg.sim import tasks as TK
from jaxemg.policy.config import EXPERT_PRESETS, InjectorConfig, ObsEncoderConfig, PolicyConfig
from jaxemg.policy.dataset import CUE_SOURCES, DemoDataset, fit_pose_stats, fit_stats, load_demos
from jaxemg.sim.expert import ScriptedExpertConfig
from jaxemg.policy.train import diffusion_loss, make_train_step
from jaxemg.rl import runner
from jaxemg.rl.run_config import RunConfig


def cpu_policy() -> PolicyConfig:
    """The tiny policy of configs/policy_cpu.py and the tests: ``test`` expert (6 blocks,
    width 32), 24x32 images, one conv stage, 16-d instruction embedding."""
    return PolicyConfig(
        expert=EXPERT_PRESETS["test"],
        obs=ObsEncoderConfig(image_size=(24, 32), channels=(8,), hidden=32, cond_dim=32, instruction_dim=16),
        injector=InjectorConfig(sem_dim=16, channels=(8,), pose_hidden=16),
    )


LR_SCHEDULES = ("constant", "cosine")


@dataclasses.dataclass(frozen=True)
class PolicyTrainConfig:
    """A policy training run (module docstring)."""

    run: RunConfig = RunConfig(name="policy", log_every=10, checkpoint_every=1000, tensorboard=False)
    """Run directory, seed (parameter init, batch order, diffusion noise), logging (metrics.csv
    rows every ``log_every`` steps) and checkpoint cadence (every ``checkpoint_every`` steps)."""
    stage: int = 1
    """1: pretrain encoder + expert (no semantic token); 2: train the injector on a frozen stage 1."""
    init_from: str = ""
    """Stage 2: the stage-1 run directory (its checkpoint ``init_step``), or a stage-2 run to
    continue (with its injector)."""
    init_step: int = -1
    """Checkpoint step of init_from; -1 = latest."""
    policy: PolicyConfig = PolicyConfig()
    """Network, injector and diffusion config (stage 2 takes all but the injector from init_from)."""
    demos_dir: str = ""
    """Demo root (DIR/<task>/*.npz at policy.obs.image_size); empty = generate into RUN_DIR/demos."""
    tasks: tuple[str, ...] = TK.PAPER_TASKS
    """Tasks to train on."""
    stage1_demos: int = 50
    """Demos per task of stage 1 ("many scripted demos")."""
    stage2_demos: int = 10
    """Demos per task of stage 2 (paper: 10)."""
    normalize_pose: bool = True
    """Stage 2: min-max normalise r_t with statistics of the stage-2 demos (stored in the
    checkpoint as PolicyStats.pose); False feeds r_t to E_pose raw, in metres (as runs saved
    before this option did)."""
    demo_seed: int = 0
    """First episode seed of generated demos."""
    demo_action_noise: float = 0.0
    """DART exploration noise of generated demos, rad (ScriptedExpertConfig.action_noise)."""
    steps: int = 10_000
    """Gradient steps."""
    batch_size: int = 64
    """Samples per step."""
    learning_rate: float = 1e-4
    """AdamW learning rate (constant after warmup_steps of linear warmup)."""
    warmup_steps: int = 0
    """Linear learning-rate warmup steps."""
    weight_decay: float = 1e-6
    """AdamW weight decay."""
    grad_clip: float = 1.0
    """Global gradient-norm clip (0 = none)."""
    lr_schedule: str = "constant"
    """After the warm-up: "constant" or "cosine" (decay to 0 at ``steps``)."""
    ema_decay: float = 0.0
    """EMA of the weights, ``ema = d * ema + (1 - d) * params`` with ``d = min(ema_decay, (1 + k) /
    (10 + k))`` at step k; checkpoints then hold the EMA as ``params`` (what evaluation and stage 2
    use) and the raw weights in the train state (resume). 0 = none."""
    stage2_cues: str = "oracle"
    """Stage-2 cues of the demos (jaxemg.policy.dataset.CUE_SOURCES): "oracle" (ground truth) or
    "field" (rendered from a Gaussian field fitted on each demo's scene, as the trials with
    Gaussian cues see them; ``python -m jaxemg.trials.field_cues DEMOS`` adds them to the files)."""
    image_shift: int = 0
    """Stage 1: random shift of every sample's frames, up to this many pixels
    (jaxemg.policy.augment); 0 = none. Stage 2 ignores it (its cue images stay aligned)."""
    stage2_trainable: tuple[str, ...] = M.STAGE2_TRAINABLE
    """Stage 2: path patterns (fnmatch, "/"-joined) of the parameters it trains; the rest stay
    bitwise frozen. Default: the paper's injector + action head; ``("*",)`` trains every
    parameter (a cue-aware pretraining pass on many demos, before the few-shot stage 2)."""

    def validate(self) -> "PolicyTrainConfig":
        require(self.stage in (1, 2), f"stage must be 1 or 2, got {self.stage}")
        for t in self.tasks:
            TK.get_task(t)
        require(len(self.tasks) >= 1, "tasks: at least one task")
        self.run.validate()
        for n in ("stage1_demos", "stage2_demos", "steps", "batch_size"):
            require(getattr(self, n) >= 1, f"{n} must be >= 1, got {getattr(self, n)}")
        require(self.learning_rate > 0, f"learning_rate must be > 0, got {self.learning_rate}")
        require(self.demo_action_noise >= 0, f"demo_action_noise must be >= 0, got {self.demo_action_noise}")
        require(self.warmup_steps >= 0 and self.weight_decay >= 0 and self.grad_clip >= 0,
                "warmup_steps, weight_decay and grad_clip must be >= 0")
        require(self.lr_schedule in LR_SCHEDULES, f"lr_schedule: expected one of {LR_SCHEDULES}, got {self.lr_schedule!r}")
        require(0.0 <= self.ema_decay < 1.0, f"ema_decay must be in [0, 1), got {self.ema_decay}")
        require(self.image_shift >= 0, f"image_shift must be >= 0, got {self.image_shift}")
        require(self.stage2_cues in CUE_SOURCES, f"stage2_cues: expected one of {CUE_SOURCES}, got {self.stage2_cues!r}")
        require(len(self.stage2_trainable) >= 1 and all(isinstance(p, str) and p for p in self.stage2_trainable),
                f"stage2_trainable: expected one or more path patterns, got {self.stage2_trainable!r}")
        return self

    def check_run(self) -> "PolicyTrainConfig":
        """Cross-field checks of a complete config (not in validate(): --set applies and
        validates one field at a time, e.g. stage=2 before init_from=...)."""
        self.validate()
        require(self.stage == 1 or bool(self.init_from), "stage 2 needs init_from=STAGE1_RUN_DIR")
        return self

    @property
    def demos_per_task(self) -> int:
        return self.stage1_demos if self.stage == 1 else self.stage2_demos


def learning_rate(cfg: PolicyTrainConfig):
    """The learning rate or schedule: linear warm-up over ``warmup_steps``, then constant or a
    cosine decay to 0 at ``steps``."""
    if cfg.lr_schedule == "cosine":
        warm = min(cfg.warmup_steps, cfg.steps - 1)
        return optax.warmup_cosine_decay_schedule(0.0, cfg.learning_rate, warm, cfg.steps, end_value=0.0)
    if cfg.warmup_steps == 0:
        return cfg.learning_rate
    return optax.linear_schedule(0.0, cfg.learning_rate, cfg.warmup_steps)


def base_optimizer(cfg: PolicyTrainConfig) -> optax.GradientTransformation:
    lr = learning_rate(cfg)
    parts = ([optax.clip_by_global_norm(cfg.grad_clip)] if cfg.grad_clip > 0 else []) + \
        [optax.adamw(lr, weight_decay=cfg.weight_decay)]
    return optax.chain(*parts)


@functools.lru_cache(maxsize=4)
def _optimizer_and_step(cfg: PolicyTrainConfig, pcfg: PolicyConfig, semantic: bool, params_def):
    """(optimizer, stage-2 labels or None, jitted train step) of one run setup: the training
    config (the whole config, of which base_optimizer reads the optimizer fields), the resolved
    policy config, the stage and the parameter tree structure (the stage-2 labels depend on it
    only).

    Memoized (the last 4 setups, keyed on these hashable values), so another :func:`train` of
    the same setup in one process (a resume after a stop, a notebook, the tests) reuses the
    compiled step instead of tracing and compiling it again, as jaxemg.rl.runner.compiled_steps
    does for PPO. Optimizers and the step are pure functions; the cache changes no result.
    """
    base = base_optimizer(cfg)
    if semantic:
        params = jax.tree_util.tree_unflatten(params_def, [0] * params_def.num_leaves)
        labels = M.stage2_labels(params, cfg.stage2_trainable)
        tx = M.stage2_optimizer(base, params, cfg.stage2_trainable)
    else:
        labels, tx = None, base
    return tx, labels, make_train_step(pcfg, semantic, tx, labels, 0 if semantic else cfg.image_shift)


ema_update = jax.jit(train_state.ema_update)
"""Jitted :func:`jaxemg.policy.train_state.ema_update`, one call per step of :func:`train`."""


def get_demos(cfg: PolicyTrainConfig, run_dir: str, progress: bool = True) -> list[dict]:
    """The run's episodes: from ``demos_dir`` or generated into ``run_dir/demos``."""
    n = cfg.demos_per_task
    if cfg.demos_dir:
        return load_demos(cfg.demos_dir, tuple(cfg.tasks), n)
    prior = os.path.join(cfg.init_from, "demos") if cfg.stage == 2 and cfg.init_from else ""
    if prior and all(len([f for f in os.listdir(os.path.join(prior, t)) if f.endswith(".npz")]) >= n
                     for t in cfg.tasks if os.path.isdir(os.path.join(prior, t))) \
            and all(os.path.isdir(os.path.join(prior, t)) for t in cfg.tasks):
        return load_demos(prior, tuple(cfg.tasks), n)   # the stage-1 run's demos (same seed stream)
    out = os.path.join(run_dir, "demos")
    ecfg = ScriptedExpertConfig(image_size=tuple(cfg.policy.obs.image_size), record_cues=True,
                                action_noise=cfg.demo_action_noise)
    summary = {t: DM.generate(t, n, out, cfg.demo_seed, ecfg, progress=progress) for t in cfg.tasks}
    with open(os.path.join(out, "summary.json"), "w") as f:
        json.dump({"seed": cfg.demo_seed, "image_size": list(ecfg.image_size), "action_noise": ecfg.action_noise,
                   "tasks": summary}, f, indent=2)
    for t, s in summary.items():
        if s["kept"] < n:
            raise RuntimeError(f"only {s['kept']}/{n} successful demos of {t} in {s['tried']} seeds")
    return load_demos(out, tuple(cfg.tasks), n)


def stage2_start(cfg: PolicyTrainConfig, key):
    """(policy config, params, stats) of stage 2 from ``init_from``: a stage-1 checkpoint (the
    injector of this config added, zero-initialised) or a stage-2 one (continued as it is: its
    injector must equal this config's; its r_t statistics are kept)."""
    step = None if cfg.init_step < 0 else cfg.init_step
    cfg1, stage, params1, stats, _ = PC.restore(cfg.init_from, step)
    if stage == 2:
        if (stats.pose is not None) != cfg.normalize_pose:
            raise C.ConfigError(f"init_from {cfg.init_from!r} was trained with normalize_pose="
                                f"{stats.pose is not None}; set normalize_pose to match")
        if cfg1.injector != cfg.policy.injector:
            diff = [f.name for f in dataclasses.fields(cfg1.injector)
                    if getattr(cfg1.injector, f.name) != getattr(cfg.policy.injector, f.name)]
            raise C.ConfigError(f"init_from {cfg.init_from!r} holds a stage-2 checkpoint whose injector differs "
                                f"from this config's in {diff} (set policy.injector.* to the checkpoint's)")
        return cfg1, params1, stats
    pcfg = dataclasses.replace(cfg1, injector=cfg.policy.injector).validate()
    return pcfg, M.init_stage2(pcfg, key, params1), stats


def stage2_stats(cfg: PolicyTrainConfig, stats, episodes: list[dict]):
    """Stage 1's statistics ``stats`` with the pose normaliser of stage 2's ``episodes`` (the r_t
    of ``cfg.stage2_cues``; None without ``cfg.normalize_pose``)."""
    if stats.pose is not None:   # continued from a stage-2 checkpoint: its E_pose learnt these
        return stats
    key = "field_pose" if cfg.stage2_cues == "field" else "target_pose"
    return stats.replace(pose=fit_pose_stats(episodes, key) if cfg.normalize_pose else None)


def _progress(step: int, total: int, loss: float, rate: float, t0: float, stream=sys.stderr) -> None:
    eta = (total - step) / rate if rate > 0 else float("inf")
    eta_s = "--" if not math.isfinite(eta) else f"{eta:.0f} s"
    stream.write(f"[{runner.bar(step / max(total, 1))}] step {step}/{total} | loss {loss:.4f} | {rate:.1f} steps/s | "
                 f"{time.time() - t0:.0f} s | ETA {eta_s}\n")
    stream.flush()


def load_run_config(run_dir: str) -> PolicyTrainConfig:
    """The resolved PolicyTrainConfig of a policy run directory (its config.json)."""
    path = os.path.join(run_dir, "config.json")
    if not os.path.exists(path):
        raise FileNotFoundError(f"{run_dir!r} is not a run directory (no config.json)")
    with open(path) as f:
        blob = json.load(f)
    if blob.get("kind") != "policy":
        raise C.ConfigError(f"{path} is not a policy run's config")
    run = with_legacy_run_fields(dict(blob["config"]))
    if isinstance(run.get("policy"), dict):
        run["policy"] = PC.with_legacy_fields(run["policy"])
    return C.from_dict(PolicyTrainConfig, run)


LEGACY_RUN_FIELDS = {"name": "name", "runs_dir": "runs_dir", "seed": "seed", "log_every": "log_every",
                     "checkpoint_every": "checkpoint_every", "max_to_keep": "keep_checkpoints"}
"""Top-level fields of PolicyTrainConfig before the shared RunConfig -> their ``run`` field."""


def with_legacy_run_fields(config: dict) -> dict:
    """A saved PolicyTrainConfig dict with the flat run fields of older runs (name, runs_dir, seed,
    log_every, checkpoint_every, max_to_keep) moved into ``run``, so old runs still load."""
    old = {k: config.pop(k) for k in list(config) if k in LEGACY_RUN_FIELDS}
    if old:
        run = dict(config.get("run") or C.to_dict(PolicyTrainConfig().run))
        run.update({LEGACY_RUN_FIELDS[k]: v for k, v in old.items()})
        config["run"] = run
    return config


def _truncate_metrics(run_dir: str, step: int) -> None:
    """Drops metrics.csv rows after ``step`` (logged after the checkpoint a resume starts from)."""
    path = os.path.join(run_dir, "metrics.csv")
    if not os.path.exists(path):
        return
    with open(path) as f:
        lines = f.read().splitlines()
    keep = lines[:1] + [ln for ln in lines[1:] if ln and int(float(ln.split(",", 1)[0])) <= step]
    with open(path + ".tmp", "w") as f:
        f.write("\n".join(keep) + "\n")
    os.replace(path + ".tmp", path)


def _optimizer_state(cfg: PolicyTrainConfig, tx, params, stats, k_train, resume_dir: str | None):
    """(params, ema, stats, opt_state, rng) to train from: fresh, or with the optimizer state, rng
    and (with ``ema_decay``: a checkpoint's params are then the EMA) the raw weights of the
    checkpoint in ``resume_dir``; every array committed to its device."""
    opt_state = tx.init(params)
    ema = params
    if resume_dir is not None:
        like = {"opt_state": opt_state, "rng": k_train, **({"params": params} if cfg.ema_decay > 0 else {})}
        restored = PC.restore_train_state(resume_dir, like)
        opt_state, k_train = restored["opt_state"], restored["rng"]
        params = restored.get("params", params)
    # A fresh state is uncommitted, a restored one committed to its device, and jit compiles once
    # per committedness: commit every array to the device it is on (no transfer), so that a
    # resumed run reuses the cached compiled step (_optimizer_and_step).
    return jax.tree_util.tree_map(
        lambda x: jax.device_put(x, next(iter(x.devices()))) if isinstance(x, jax.Array) else x,
        (params, ema, stats, opt_state, k_train))


def train(cfg: PolicyTrainConfig, run_dir: str | None = None, progress: bool = True,
          episodes: list[dict] | None = None, resume: bool = False,
          stop_after: int | None = None) -> tuple[dict, str]:
    """Runs a training job (module docstring); returns (final state, run_dir).

    Args:
      episodes: use these instead of reading / generating demos (tests).
      resume: continue ``run_dir`` from its latest checkpoint (params, normaliser, optimizer
        state, rng and step; ``cfg`` is the run's config.json, possibly with more ``steps``).
        Batches and noise depend only on (seed, step), so N + M steps in two runs equal N + M
        in one.
      stop_after: stop after this many new steps (checkpointed; resume later).
    The state is ``{"params", "stats", "opt_state", "rng", "step", "policy", "ema"}`` (``policy``:
    the resolved PolicyConfig; ``ema``: the EMA weights, ``params`` itself without ``ema_decay``).
    """
    cfg.check_run()
    C.validate(cfg.policy)
    if resume and not run_dir:
        raise ValueError("resume needs run_dir")
    if stop_after is not None and stop_after < 1:
        raise ValueError(f"stop_after must be >= 1, got {stop_after}")
    run_dir = run_dir or runner.new_run_dir(cfg.run.runs_dir, cfg.run.name)
    os.makedirs(run_dir, exist_ok=True)
    key = jax.random.PRNGKey(cfg.run.seed)
    k_init, k_train = jax.random.split(key)
    semantic = cfg.stage == 2
    start = 0
    if resume:
        pcfg, stage, params, stats, meta = PC.restore(run_dir)
        if stage != cfg.stage:
            raise C.ConfigError(f"{run_dir}: checkpoint of stage {stage}, config says stage {cfg.stage}")
        start = int(meta["step"])
        cfg = dataclasses.replace(cfg, policy=pcfg)
        _truncate_metrics(run_dir, start)
    elif semantic:
        pcfg, params, stats = stage2_start(cfg, k_init)
        cfg = dataclasses.replace(cfg, policy=pcfg)
    else:
        pcfg = cfg.policy.validate()
    C.save_json(cfg, os.path.join(run_dir, "config.json"), {"kind": "policy"})
    if episodes is None:
        episodes = get_demos(cfg, run_dir, progress)
    ds = DemoDataset.build(pcfg, episodes, semantic, cfg.stage2_cues)
    if not resume:   # statistics from this run's demos (stage 2 adds r_t's to the prior's)
        if semantic:
            stats = stage2_stats(cfg, stats, episodes)
        else:
            params = M.init_stage1(pcfg, k_init)
            stats = fit_stats(episodes)
    tx, labels, step_fn = _optimizer_and_step(cfg, pcfg, semantic, jax.tree_util.tree_structure(params))
    use_ema = cfg.ema_decay > 0
    params, ema, stats, opt_state, k_train = _optimizer_state(cfg, tx, params, stats, k_train,
                                                              run_dir if resume else None)
    if progress:
        print(f"stage {cfg.stage}: {len(episodes)} episodes ({len(cfg.tasks)} tasks), {len(ds)} samples, "
              f"{M.count_params(params):,} parameters, {cfg.steps} steps x {cfg.batch_size}; run {run_dir}",
              file=sys.stderr)
    log = runner.MetricsLog(run_dir, tensorboard=cfg.run.tensorboard)
    meta = {"train_config": C.to_dict(cfg)}

    def save(step):
        train_state = {"opt_state": opt_state, "rng": k_train, **({"params": params} if use_ema else {})}
        PC.save(run_dir, step, pcfg, cfg.stage, ema if use_ema else params, stats, {**meta, "step": step},
                cfg.run.keep_checkpoints, train_state=train_state)

    t0 = time.time()
    t_last, s_last = t0, start
    end = cfg.steps if stop_after is None else min(cfg.steps, start + stop_after)
    done = start
    try:
        for s in range(start, end):
            batch = ds.batch(cfg.batch_size, cfg.run.seed, s)
            params, opt_state, m = step_fn(params, opt_state, stats, batch, jax.random.fold_in(k_train, s))
            if use_ema:
                ema = ema_update(ema, params, s, cfg.ema_decay)
            done = s + 1
            if done % cfg.run.log_every == 0 or done in (cfg.steps, end):
                loss, gn = float(m["loss"]), float(m["grad_norm"])
                if not (math.isfinite(loss) and math.isfinite(gn)):
                    raise runner.TrainingDiverged(f"step {done}: loss {loss}, grad_norm {gn}")
                now = time.time()
                rate = (done - s_last) / max(now - t_last, 1e-9)
                t_last, s_last = now, done
                log.write({"step": done, "loss": loss, "grad_norm": gn, "samples_per_s": rate * cfg.batch_size,
                           "seconds": now - t0})
                if progress:
                    _progress(done, cfg.steps, loss, rate, t0)
            if done % cfg.run.checkpoint_every == 0 or done in (cfg.steps, end):
                save(done)
    finally:
        log.close()
    state = {"params": params, "stats": stats, "opt_state": opt_state, "rng": k_train, "step": done,
             "policy": pcfg, "ema": ema}
    return state, run_dir


def _demo_batch(run_dir: str, episodes: list[dict], samples: int, seed: int, step: int | None):
    """(cfg, stage, params, stats, Batch) of checkpoint ``step`` and ``samples`` distinct random
    steps of ``episodes`` (index draw seeded by ``seed``; cues included for a stage-2 run)."""
    pcfg, stage, params, stats, _ = PC.restore(run_dir, step)
    ds = DemoDataset.build(pcfg, episodes, stage == 2)
    b = ds.samples(np.random.default_rng(seed).choice(len(ds), size=min(samples, len(ds)), replace=False))
    return pcfg, stage, params, stats, b


def offline_action_mse(run_dir: str, episodes: list[dict], samples: int = 64, seed: int = 0,
                       step: int | None = None) -> dict:
    """Offline metric: MSE (raw units) between sampled chunks of checkpoint ``step`` and the demo
    chunks of ``samples`` random steps of ``episodes`` (real steps only), per action dimension
    and overall. Not a closed-loop success rate."""
    pcfg, stage, params, stats, b = _demo_batch(run_dir, episodes, samples, seed, step)
    pred = M.sample_actions(pcfg, stage == 2, params, stats, b.obs, b.cues, jax.random.PRNGKey(seed))
    per_dim, mse = _masked_mse(pred, b.actions, b.mask)
    return {"stage": stage, "samples": int(b.actions.shape[0]), "action_mse": float(mse),
            "action_mse_per_dim": [float(x) for x in per_dim]}


@jax.jit
def _masked_mse(pred, actions, mask):
    """((A,) squared error of (B, T, A) chunks summed over the real steps (``mask`` (B, T)) and
    divided by their number, its mean over A), in one compiled program."""
    err = jnp.square(pred - actions) * mask[..., None]
    per_dim = jnp.sum(err, axis=(0, 1)) / jnp.maximum(jnp.sum(mask), 1.0)
    return per_dim, jnp.mean(per_dim)


def cue_reliance_losses(pcfg, params: dict, stats, batch, key: jax.Array) -> tuple[float, float]:
    """(loss with each sample's own cues, loss with the cues of the sample half a batch away) of
    a stage-2 policy on ``batch`` (same diffusion noise and timesteps): the diffusion loss of
    :func:`jaxemg.policy.train.diffusion_loss`. Equal when the policy ignores the semantic token
    (exactly so at the start of stage 2: the zero-initialised Proj); the gap is how much the
    policy's noise prediction leans on the cues."""
    b = batch.actions.shape[0]
    if b < 2 or batch.cues is None:
        raise ValueError(f"cue reliance needs a stage-2 batch of >= 2 samples with cues (got {b}, "
                         f"cues {'set' if batch.cues is not None else 'None'})")
    own = _shifted_cue_loss(pcfg, params, stats, batch, key, 0)
    other = _shifted_cue_loss(pcfg, params, stats, batch, key, b // 2)
    return float(own), float(other)


@functools.partial(jax.jit, static_argnums=(0,))
def _shifted_cue_loss(pcfg, params, stats, batch, key, shift):
    """The stage-2 diffusion loss of ``batch`` with its cues rolled by ``shift`` samples along
    the batch (0: the own cues). Jitted with ``shift`` traced, so that both losses of
    :func:`cue_reliance_losses` run one compiled program (op by op they compiled ~200)."""
    cues = jax.tree_util.tree_map(lambda x: jnp.roll(x, shift, axis=0), batch.cues)
    return diffusion_loss(pcfg, True, params, stats, batch.replace(cues=cues), key)


def cue_reliance(run_dir: str, episodes: list[dict], samples: int = 256, seed: int = 0,
                 step: int | None = None) -> dict:
    """Offline check that a stage-2 run uses its semantic token: :func:`cue_reliance_losses` on
    ``samples`` random steps of ``episodes`` (with cue arrays). Returns {loss_own_cues,
    loss_other_cues, ratio (other / own; 1 = the cues are ignored), samples}."""
    pcfg, stage, params, stats, b = _demo_batch(run_dir, episodes, samples, seed, step)
    if stage != 2:
        raise ValueError(f"{run_dir}: cue reliance is a stage-2 metric (this run is stage {stage})")
    own, other = cue_reliance_losses(pcfg, params, stats, b, jax.random.PRNGKey(seed))
    return {"loss_own_cues": own, "loss_other_cues": other, "ratio": other / max(own, 1e-12),
            "samples": int(b.actions.shape[0])}
