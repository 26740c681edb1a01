"""Scene cues of a task scene rendered from a fitted semantic Gaussian field (the paper's cues).

The alternative to the ground-truth cues of :mod:`jaxemg.sim.oracle_cues` for the closed-loop
trials (:mod:`jaxemg.trials.rollout`, ``RolloutConfig.cues``). :class:`GaussianCueSource` is
built once at the start of a trial:

1. the first view: the wrist camera at the arm's current joints ``q0``
   (:func:`jaxemg.sim.render.arm_camera_pose` from the fixed base pose, intrinsics
   :func:`~jaxemg.sim.render.wrist_camera_K`), rendered at :attr:`GaussianCueConfig.fit_size`
   from the task scene's current state (:mod:`jaxemg.sim.task_views`: the static scene, the
   robot masked out);
2. :func:`jaxemg.grounding.pipeline.ground` with ``view_mode`` "active" (the first view + the 3
   planned views, the paper's 4) or "single" (the first view only: the "single-view semantics"
   ablation), the simulation's oracle features (:class:`jaxemg.features.oracle.OracleFeatures`)
   and text encoder, and the phrase of the first pick object (its class name, found in the
   instruction through :data:`PHRASES`; the container the instruction also names is not the
   target); ``capture_fn`` renders the planned ``T_cw`` of the same state;
3. per pick object: relevance s_k, support and position on the fitted Gaussians
   (:func:`jaxemg.grounding.localize.localize_candidates` with that object's phrase; the first
   one is the pipeline's own result) and its per-Gaussian cue values, all at construction.

The field is fitted **once**, at the start of the trial: objects that move later keep their
start position in the field (the paper grounds once too). For the ordered task the later pick
objects are queried from the same field (cheap: no new views, no new fit).

:meth:`GaussianCueSource.render` gives the cue fields of the wrist camera at joints ``q`` (the
same FK camera, so the cues line up with the wrist RGB ``wrist_cam``; tests check the poses
agree) at the policy's image size, as :func:`jaxemg.grounding.cues.render_cues` renders them
(its per-Gaussian values, whose PCA of the CLIP features costs an eigendecomposition, are
computed once per target: :func:`~jaxemg.grounding.cues.cue_values`): the
same keys, shapes and dtypes as :func:`jaxemg.sim.oracle_cues.cue_fields` (heatmap,
occupancy, alpha (H, W), pca (H, W, 3), pose (4,) = [target in the base footprint frame (m),
h* (0 stand / 1 crouch)], all float32). Unlike the ground truth, the fields are soft at the
edges (composited opacity; with ``GaussianCueConfig.heatmap="relevance"`` H_t is the soft
relevance everywhere) and nothing occludes the objects (the fingers are not in the field).
"""
from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxemg import views as V
from jaxemg.features.oracle import CLIP_DIM, DINO_DIM, OracleConfig, OracleFeatures, text_embedding
from jaxemg.grounding import cues as GC
from jaxemg.grounding import pipeline as P
from jaxemg.grounding.localize import FOUND, STATUS_NAMES, localize_candidates
from jaxemg.sim import task_views as TV
from jaxemg.sim.render import arm_camera_pose, wrist_camera_K
from jaxemg.splat.camera import make_camera
from jaxemg.splat.decoder import decode_gaussians
from jaxemg.splat.fit import FitConfig, raster_for_size

VIEW_MODES = ("active", "single")
HEATMAPS = ("support", "relevance")
PHRASES: dict[str, tuple[str, ...]] = {"plush_toy": ("plush_toy", "plush toy", "toy")}
"""Words of the instructions that name a class (default: the class name itself); all of them
encode to the class's oracle text embedding."""


@dataclasses.dataclass(frozen=True)
class GaussianCueConfig:
    """Settings of :class:`GaussianCueSource` (sizes in pixels)."""

    fit_size: tuple[int, int] = (96, 128)
    """(H, W) of the grounding views the field is fitted to."""
    iterations: int = 150
    """Fit iterations (:class:`jaxemg.splat.fit.FitConfig`)."""
    capacity: int = 0
    """Gaussian capacity; 0 = 0.08 per pixel of the fitted views (1, or 1 + num_views), 1k..50k."""
    num_views: int = 3
    """Planned views of the "active" mode (fitted together with the first one)."""
    oracle_noise: float = 0.0
    """Noise of the oracle feature maps (:class:`jaxemg.features.oracle.OracleConfig`)."""
    clip_dim: int = CLIP_DIM
    """Width of the oracle's CLIP vectors (and its text embeddings): 512 = ViT-B/16; smaller is
    cheaper (the decoder, the PCA's eigendecomposition) for CPU checks."""
    dino_dim: int = DINO_DIM
    """Width of the oracle's DINO vectors."""
    show_robot: bool = False
    """Render the robot in the grounding views (:mod:`jaxemg.sim.task_views`)."""
    heatmap: str = "support"
    """What H_t composites: "support" (the target support's indicator, 1 on the localized
    object's Gaussians, 0 elsewhere: the binary form of the ground-truth masks the stage-2
    policies are trained on, :mod:`jaxemg.sim.oracle_cues`) or "relevance" (the soft s_k of
    :func:`jaxemg.grounding.cues.cue_values`, the paper's; its floor off the target is the
    softmax's 1 / (1 + negatives), a cue a mask-trained policy never saw)."""

    def validate(self) -> "GaussianCueConfig":
        if len(self.fit_size) != 2 or min(self.fit_size) < 8:
            raise ValueError(f"fit_size: expected (H, W) >= 8 px, got {self.fit_size}")
        for n in ("iterations", "num_views", "clip_dim", "dino_dim"):
            if getattr(self, n) < 1:
                raise ValueError(f"{n} must be >= 1, got {getattr(self, n)}")
        if self.capacity < 0:
            raise ValueError(f"capacity must be >= 0 (0 = auto), got {self.capacity}")
        if self.heatmap not in HEATMAPS:
            raise ValueError(f"heatmap: expected one of {HEATMAPS}, got {self.heatmap!r}")
        if not self.oracle_noise >= 0:
            raise ValueError(f"oracle_noise must be >= 0, got {self.oracle_noise}")
        return self


_pca_jit = jax.jit(GC.semantic_pca)


def _phrase_vocabulary(cls: str) -> tuple[str, ...]:
    return PHRASES.get(cls, (cls,))


def _encoder(cls_of: dict[str, str], dim: int):
    return lambda s: text_embedding(cls_of.get(s, s), dim)


class GaussianCueSource:
    """Cues of one trial from a semantic Gaussian field (module docstring).

    Args:
      scene: the TaskScene; data: its MjData at the start of the trial (the grounding state);
      q0: (6,) arm joints of the first view, rad (the arm's current joints);
      image_size: (H, W) of the policy's images (the rendered cues);
      view_mode: "active" or "single"; config: GaussianCueConfig.
    Attributes:
      out: the pipeline's GroundOutput; ground_s: wall seconds of steps 1-3 (renders, features,
      plan, fit (its jit compile included), localization of every pick object, their cue values);
      phrases, status: per pick object (index into ``scene.objects``) its phrase and localization
      status ("found", "not found", "rejected: planar").
    """

    def __init__(self, scene, data, q0, image_size: tuple[int, int], view_mode: str = "active",
                 config: GaussianCueConfig = GaussianCueConfig()):
        if view_mode not in VIEW_MODES:
            raise ValueError(f"view_mode: expected one of {VIEW_MODES}, got {view_mode!r}")
        cfg = config.validate()
        if len(image_size) != 2 or min(image_size) < 1:
            raise ValueError(f"image_size: expected (H, W) >= 1 px, got {image_size}")
        t0 = time.perf_counter()
        self.scene, self.config, self.view_mode = scene, cfg, view_mode
        self.H, self.W = (int(x) for x in image_size)
        self.base_pos = np.asarray(scene.base_pos, np.float64)
        self.base_quat = np.asarray(scene.base_quat, np.float64)
        self.picks = [k for k, o in enumerate(scene.objects) if o.role == "pick"]
        fh, fw = (int(x) for x in cfg.fit_size)
        nv = 1 if view_mode == "single" else 1 + cfg.num_views
        cap = cfg.capacity or int(min(50_000, max(1_000, round(0.08 * nv * fh * fw / 500) * 500)))
        fit = FitConfig(capacity=cap, raster=raster_for_size(fw, fh), overflow="warn", iterations=cfg.iterations)
        pcfg = P.PipelineConfig(view_mode=view_mode, fit=fit,
                                views=dataclasses.replace(P.PipelineConfig().views, num_views=cfg.num_views))
        first = scene.objects[self.picks[0]].class_name
        # a task scene's photo display pictures the first pick (jaxemg.sim.task_scene), and real
        # CLIP features score such a photo as its subject (jaxemg.features.oracle.OracleConfig)
        depicts = first if any(o.class_name == "photo" for o in scene.objects) else None
        oracle = OracleFeatures(OracleConfig(patch=max(1, round(14 * fw / 640)), map_width=min(64, fw),
                                             noise=cfg.oracle_noise, clip_dim=cfg.clip_dim,
                                             dino_dim=cfg.dino_dim, photo_depicts=depicts))
        cls_of = {w: o.class_name for o in scene.objects for w in _phrase_vocabulary(o.class_name)}
        self._encode = _encoder(cls_of, cfg.clip_dim)
        with TV.TaskViewRenderer(scene, fw, fh, TV.TaskViewConfig(show_robot=cfg.show_robot)) as r:
            r.sync(data)
            K = wrist_camera_K(fw, fh)
            first_view = r.render([(K, arm_camera_pose(q0, self.base_pos, self.base_quat))])
            capture = lambda T, q: r.render([(K, np.asarray(t, np.float64)) for t in np.asarray(T)])  # noqa: E731
            self.out = P.ground(scene.task.instruction, first_view, capture, pcfg, feature_source=oracle,
                                encode_text=self._encode, q_current=np.asarray(q0, np.float32),
                                base_pos=self.base_pos, base_quat=self.base_quat,
                                vocabulary=_phrase_vocabulary(first))
        self._grounding = pcfg.grounding
        self._crouch_below = pcfg.crouch_below
        g, dec = self.out.fit.gaussians, self.out.fit.decoder
        self.gaussians = g
        self.f_clip = decode_gaussians(dec, g)[0]
        self.pca = jax.block_until_ready(_pca_jit(self.f_clip, g.opacity() * g.valid))
        self._cameras = jnp.asarray(V.invert_rigid(np.asarray(self.out.views.T_cw))[:, :3, 3], jnp.float32)
        self._base_pos32 = jnp.asarray(self.base_pos, jnp.float32)
        self._base_quat32 = jnp.asarray(self.base_quat, jnp.float32)
        self.phrases = {self.picks[0]: self.out.phrase}
        self.status = {}
        self._targets = {self.picks[0]: self._target_of(self.picks[0], self.out.result)}
        for k in self.picks[1:]:
            self.target(k)
        self.ground_s = time.perf_counter() - t0

    def _target_of(self, k: int, res) -> tuple:
        p = jnp.asarray(res.position, jnp.float32)
        mode = jnp.float32(float(p[2]) < self._crouch_below)
        heat = res.support.astype(jnp.float32) if self.config.heatmap == "support" else res.relevance
        vals = jax.block_until_ready(GC.cue_values_jit(self.gaussians, self.f_clip, heat, res.support, p,
                                                       pca=self.pca))
        self.status[k] = STATUS_NAMES[int(res.status)]
        return vals, p, mode, int(res.status) == FOUND

    def target(self, current: int) -> tuple:
        """(per-Gaussian cue values (N, 5) (:func:`jaxemg.grounding.cues.cue_values`), target
        position (3,) world m, h* (), found) of pick object ``current`` (index into
        ``scene.objects``; every pick object is localized at construction)."""
        if current not in self._targets:
            if current not in self.picks:
                raise ValueError(f"current: object {current} is not a pick object ({self.picks})")
            cls = self.scene.objects[current].class_name
            phrase = P.target_phrase(self.scene.task.instruction, _phrase_vocabulary(cls))
            if phrase not in _phrase_vocabulary(cls):
                phrase = cls
            e_pos = jnp.asarray(self._encode(phrase), jnp.float32)
            e_neg = jnp.stack([jnp.asarray(self._encode(n), jnp.float32) for n in self._grounding.negatives])
            chosen, _ = localize_candidates(self.gaussians, self.f_clip, e_pos, e_neg, self._grounding,
                                            self._cameras)
            self.phrases[current] = phrase
            self._targets[current] = self._target_of(current, chosen)
        return self._targets[current]

    def locate(self, cls: str) -> tuple[np.ndarray, str]:
        """(position (3,) float64, world m; status) of the object class ``cls`` (e.g. the
        container the instruction names) localized on the fitted field with its phrase, as the
        pick objects are; position NaN unless the status is "found"."""
        e_pos = jnp.asarray(self._encode(_phrase_vocabulary(cls)[0]), jnp.float32)
        e_neg = jnp.stack([jnp.asarray(self._encode(n), jnp.float32) for n in self._grounding.negatives])
        chosen, _ = localize_candidates(self.gaussians, self.f_clip, e_pos, e_neg, self._grounding, self._cameras)
        found = int(chosen.status) == FOUND
        return (np.asarray(chosen.position, np.float64) if found else np.full(3, np.nan)), STATUS_NAMES[int(chosen.status)]

    def move_base(self, base_pos, base_quat) -> None:
        """The base now stands at ``base_pos`` (3,) m / ``base_quat`` (4,) wxyz, world: later
        :meth:`render` calls place the wrist camera and the pose cue's footprint frame there (the
        field stays where it was fitted)."""
        self.base_pos = np.asarray(base_pos, np.float64).reshape(3)
        self.base_quat = np.asarray(base_quat, np.float64).reshape(4)
        self._base_pos32 = jnp.asarray(self.base_pos, jnp.float32)
        self._base_quat32 = jnp.asarray(self.base_quat, jnp.float32)

    def close(self) -> None:
        """Nothing to release (the grounding's renderer is closed after the fit); cue sources
        share this method so that their callers close any of them alike."""

    def render(self, q, current: int, size: tuple[int, int] | None = None) -> dict[str, np.ndarray]:
        """Cue fields of the wrist camera at arm joints ``q`` (6,) rad, for pick object
        ``current``: heatmap, occupancy, alpha (H, W), pca (H, W, 3), pose (4,), float32
        (the keys of :func:`jaxemg.sim.oracle_cues.cue_fields`); ``size``: (H, W), default the
        policy's ``image_size``."""
        H, W = (self.H, self.W) if size is None else (int(size[0]), int(size[1]))
        vals, p, mode, _ = self.target(current)
        cam = make_camera(wrist_camera_K(W, H), arm_camera_pose(q, self.base_pos, self.base_quat), W, H)
        c = GC.render_cue_values_jit(self.gaussians, vals, p, mode, self._base_pos32, self._base_quat32, cam,
                                     raster_for_size(W, H))
        return {k: np.asarray(getattr(c, k), np.float32) for k in ("heatmap", "occupancy", "pca", "alpha", "pose")}
