"""The whole grounding pipeline: instruction + first wrist view -> target, pose and stance.

``ground(instruction, first_view, capture_fn, config, ...)`` runs, timing each stage:

1. ``phrase``: the target phrase q(l) of the instruction (:func:`target_phrase`) and its text
   embedding plus the negatives' (``encode_text``);
2. ``features_first``: CLIP/DINO maps of the first view (``feature_source.extract``);
3. ``plan``: the wrist views to capture (``config.view_mode``): "active" (the paper's J(v)
   greedy plan from the first view's coarse support, IK-feasible,
   :func:`jaxemg.grounding.active_views.plan_views`), "random" (``views.num_views`` feasible
   candidates of the same plan drawn with ``config.seed``) or "single" (the first view only);
   with ``include_first_view`` the first view joins the captured ones (1 + 3 = the paper's 4);
4. ``capture``: ``capture_fn(T_cw (K, 4, 4), q (K, 6)) -> Views`` (a simulator render, or the
   robot moving its arm and returning VGGT-convention views);
5. ``features``: maps of the captured views;
6. ``fit``: the semantic Gaussians (:func:`jaxemg.splat.fit.fit`);
7. ``localize``: per-Gaussian CLIP features (decoded), relevance, candidate clusters, planar
   check (:func:`jaxemg.grounding.localize.localize_candidates`);
8. ``stance``: (x*, y*, psi*, h*) from the target (:func:`jaxemg.robot.stance.stance_in_world`)
   and the target in the base frame.

Timings are wall seconds after ``block_until_ready``; the first call of a shape includes its
jit compiles (``GroundOutput.timings["compile_fit"]`` separates the fit's).
"""
from __future__ import annotations

import dataclasses
import re
import time
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxemg import views as V
from jaxemg.grounding.active_views import ViewPlan, plan_views
from jaxemg.grounding.config import GroundingConfig, ViewPlanConfig
from jaxemg.grounding.localize import (FOUND, REASONS, STATUS_NAMES, GroundingResult, describe,
                                       localize_candidates)
from jaxemg.robot.stance import Stance, stance_in_world, world_to_footprint
from jaxemg.splat.decoder import decode_gaussians
from jaxemg.splat.fit import FitConfig, FitResult, fit, raster_for_size

VIEW_MODES = ("active", "random", "single")


@dataclasses.dataclass(frozen=True)
class PipelineConfig:
    """Settings of :func:`ground`."""

    view_mode: str = "active"
    """"active" (the paper's plan), "random" (random feasible candidates) or "single"."""
    grounding: GroundingConfig = GroundingConfig()
    """Localization (relevance, support, candidates, planar check)."""
    views: ViewPlanConfig = ViewPlanConfig(num_views=3)
    """View planning (candidate rings, IK, J(v) weights, number of planned views)."""
    include_first_view: bool = True
    """Fit the first view together with the planned ones ("active" / "random"): the paper's 4
    views are the first image plus 3 planned ones (``views.num_views=3``)."""
    fit: FitConfig = FitConfig(capacity=20_000, overflow="warn", background="learn")
    """Semantic Gaussian fit of the captured views. Default: FitConfig with capacity 20000,
    overflow "warn" and a learned background (FitConfig's own default is the fixed mean;
    docs/decisions.md, "Grounding: learned fit background")."""
    fit_downsample: int = 1
    """Fit the captured views at 1/this resolution (Views.downsampled: box-averaged images,
    centre-sampled depth and points); the plan, the feature maps and localization are
    unchanged. 1: full resolution. Meant for 640 x 480 wrist images, whose full-resolution fit
    is most of the grounding time; fit.capacity and fit.raster should suit the fitted size:
    :func:`pipeline_for_size` sets them."""
    stance_d_x: float = 0.35
    """Stance stand-off behind the object along the base's forward axis, m (robot.stance)."""
    stance_d_y: float = 0.20
    """Lateral stance stand-off, m."""
    crouch_below: float = 0.30
    """h* = crouch iff the target's world z is below this, m (the paper's rule)."""
    seed: int = 0
    """Seed of the "random" view mode."""

    def validate(self) -> "PipelineConfig":
        if self.view_mode not in VIEW_MODES:
            raise ValueError(f"view_mode: expected one of {VIEW_MODES}, got {self.view_mode!r}")
        f = self.fit_downsample
        if isinstance(f, bool) or not isinstance(f, int) or f < 1:
            raise ValueError(f"fit_downsample: expected a positive int, got {f!r}")
        self.grounding.validate()
        self.views.validate()
        self.fit.validate()
        return self


def pipeline_for_size(width: int, height: int, fit_downsample: int = 1, iterations: int | None = None,
                      capacity: int | None = None, **fields) -> PipelineConfig:
    """PipelineConfig for wrist images of (width, height) px fitted at 1/fit_downsample.

    The fit's capacity follows the fitted pixel count (0.08 Gaussians per pixel of the 4 fitted
    views, rounded to 500, within [1000, 50000]) and its rasterizer settings
    :func:`jaxemg.splat.fit.raster_for_size` of the fitted size; ``iterations`` / ``capacity``
    override the fit's; other keyword arguments set PipelineConfig fields. Grounding time of
    640 x 480 views fitted at 128 x 96 (fit_downsample=5): docs/results.md, "Grounding accuracy"."""
    if fit_downsample < 1 or width // fit_downsample < 8 or height // fit_downsample < 8:
        raise ValueError(f"fit_downsample={fit_downsample!r} leaves no image of {width} x {height} px "
                         f"(a positive int with >= 8 px per side)")
    fw, fh = width // fit_downsample, height // fit_downsample
    cap = capacity or int(min(50_000, max(1_000, round(0.08 * 4 * fw * fh / 500) * 500)))
    fit_cfg = dataclasses.replace(PipelineConfig().fit, capacity=cap, raster=raster_for_size(fw, fh))
    if iterations is not None:
        fit_cfg = dataclasses.replace(fit_cfg, iterations=iterations)
    return PipelineConfig(fit=fit_cfg, fit_downsample=fit_downsample, **fields).validate()


@dataclasses.dataclass
class GroundOutput:
    """Result of :func:`ground` (host-side values).

    phrase: the target phrase; status: "found" / "not found" / "rejected: planar"; reason: text;
    result: the chosen GroundingResult (world frame); candidates: all candidate clusters'
    results (leading axis C); position_world (3,) m; position_base (3,) m in the current base
    footprint frame (x forward, y left from the base, yaw only; z = height above the floor); stance: Stance in the world (x, y m, psi rad, mode 0 stand / 1 crouch);
    plan: the ViewPlan (None for "single"); views: the captured Views; fit: FitResult;
    timings: seconds per stage (module docstring) and "total"; notes: what went differently
    from the plan (e.g. no IK-feasible view: the first view alone was used).
    """
    phrase: str
    status: str
    reason: str
    result: GroundingResult
    candidates: GroundingResult
    position_world: np.ndarray
    position_base: np.ndarray
    stance: Stance
    plan: ViewPlan | None
    views: Any
    fit: FitResult
    timings: dict[str, float]
    notes: list[str] = dataclasses.field(default_factory=list)

    @property
    def found(self) -> bool:
        return self.status == STATUS_NAMES[FOUND]

    def summary(self) -> str:
        t = ", ".join(f"{k} {v:.2f} s" for k, v in self.timings.items())
        return f"'{self.phrase}': {describe(self.result)}; timings: {t}"


def target_phrase(instruction: str, vocabulary: Sequence[str] | None = None) -> str:
    """q(l): the first vocabulary entry named in the instruction (longest entries first at the
    same position, whole words, case-insensitive), else the instruction with a leading verb
    phrase ("pick up the", "grasp a", ...) and trailing "... into/onto/in/on the ..." removed."""
    text = instruction.strip()
    if not text:
        raise ValueError("instruction: empty")
    low = text.lower()
    if vocabulary:
        best = None
        for name in sorted(vocabulary, key=len, reverse=True):
            m = re.search(r"\b" + re.escape(name.lower()) + r"s?\b", low)
            if m and (best is None or m.start() < best[0]):
                best = (m.start(), name)
        if best is not None:
            return best[1]
    low = re.sub(r"^(please\s+)?(pick up|pick|grasp|grab|take|find|fetch|get|put|place|move|bring)\s+", "", low)
    low = re.sub(r"\s+(into|onto|in|on|to|inside|next to)\s+.*$", "", low)
    low = re.sub(r"^(the|a|an)\s+", "", low)
    return low.strip() or text


def _timed(timings: dict, name: str, fn, *args, **kwargs):
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args, **kwargs))
    timings[name] = timings.get(name, 0.0) + time.perf_counter() - t0
    return out


def random_plan(plan: ViewPlan, k: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    feas = np.flatnonzero(np.asarray(plan.candidates.feasible))
    pick = np.random.default_rng(seed).choice(feas, size=min(k, feas.size), replace=False)
    return np.asarray(plan.candidates.T_cw)[pick], np.asarray(plan.candidates.q)[pick]


def ground(instruction: str, first_view, capture_fn: Callable, config: PipelineConfig = PipelineConfig(), *,
           feature_source, encode_text: Callable[[str], Any], q_current, base_pos, base_quat,
           vocabulary: Sequence[str] | None = None) -> GroundOutput:
    """Instruction + first wrist view -> target pose and stance (module docstring).

    Args:
      instruction: e.g. "put the banana in the bowl".
      first_view: one-view Views (VGGT convention) from the wrist camera at ``q_current``.
      capture_fn: (T_cw (K, 4, 4) OpenCV world-to-camera, q (K, 6) arm joints, rad) -> Views of
        those K views.
      config: PipelineConfig.
      feature_source: a FeatureSource (``extract(views) -> FeatureMaps``): the simulation oracle
        or ``jaxemg.features.extract.ModelFeatures``.
      encode_text: phrase -> (Dc,) CLIP-space text embedding (oracle: ``text_embedding``).
      q_current: (6,) arm joints, rad; base_pos (3,) m, base_quat (4,) wxyz: the fixed Go2 base.
      vocabulary: optional object names for :func:`target_phrase`.
    Returns:
      GroundOutput.
    """
    cfg = config.validate()
    if getattr(first_view, "num_views", 1) != 1:
        raise ValueError(f"first_view: expected one view, got {first_view.num_views}")
    timings: dict[str, float] = {}
    notes: list[str] = []
    t_all = time.perf_counter()
    t0 = time.perf_counter()
    phrase = target_phrase(instruction, vocabulary)
    e_pos = jnp.asarray(encode_text(phrase), jnp.float32)
    e_neg = jnp.stack([jnp.asarray(encode_text(n), jnp.float32) for n in cfg.grounding.negatives])
    timings["phrase"] = time.perf_counter() - t0
    base_pos = jnp.asarray(base_pos, jnp.float32)
    base_quat = jnp.asarray(base_quat, jnp.float32)

    plan = None
    if cfg.view_mode == "single":
        views = first_view
    else:
        fm1 = _timed(timings, "features_first", feature_source.extract, first_view)
        plan = _timed(timings, "plan", plan_views, first_view, fm1.clip, e_pos, e_neg, q_current, base_pos,
                      base_quat, cfg.views, cfg.grounding)
        if cfg.view_mode == "active":
            ok = np.asarray(plan.ok)
            T_sel, q_sel = np.asarray(plan.T_cw)[ok], np.asarray(plan.q)[ok]
        else:
            T_sel, q_sel = random_plan(plan, cfg.views.num_views, cfg.seed)
        if 0 < len(T_sel) < cfg.views.num_views:
            notes.append(f"only {len(T_sel)} of {cfg.views.num_views} planned views available "
                         f"({plan.num_feasible} of {plan.num_candidates} candidate poses IK-feasible)")
        if len(T_sel) == 0:
            notes.append("no IK-feasible candidate view: grounded from the first view only")
            views = first_view
        else:
            views = _timed(timings, "capture", capture_fn, T_sel, q_sel)
            if cfg.include_first_view:
                views = V.concat_views(first_view, views)
    fm = _timed(timings, "features", feature_source.extract, views)
    fit_views = views
    if cfg.fit_downsample > 1:
        fit_views = _timed(timings, "downsample", views.downsampled, cfg.fit_downsample)
    res_fit = fit(fit_views, cfg.fit, fm)
    timings["fit"] = res_fit.timings["total"] - res_fit.timings["compile"]
    timings["compile_fit"] = res_fit.timings["compile"]

    cameras = jnp.asarray(V.invert_rigid(np.asarray(views.T_cw))[:, :3, 3], jnp.float32)  # (V, 3) world

    def _loc(g, dec):
        f_clip, _ = decode_gaussians(dec, g)
        return localize_candidates(g, f_clip, e_pos, e_neg, cfg.grounding, cameras)

    chosen, cands = _timed(timings, "localize", _loc, res_fit.gaussians, res_fit.decoder)
    p = jnp.asarray(chosen.position, jnp.float32)
    st = _timed(timings, "stance", stance_in_world, p, base_pos, base_quat, cfg.stance_d_x, cfg.stance_d_y,
                cfg.crouch_below)
    p_base = np.asarray(world_to_footprint(p, base_pos, base_quat))
    timings["total"] = time.perf_counter() - t_all
    return GroundOutput(phrase=phrase, status=STATUS_NAMES[int(chosen.status)], reason=REASONS[int(chosen.reason)],
                        result=chosen, candidates=cands, position_world=np.asarray(p), position_base=p_base,
                        stance=st, plan=plan, views=views, fit=res_fit, timings=timings, notes=notes)


