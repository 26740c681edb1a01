"""Typed configuration of Gaussian-level localization (relevance, support, pose, planar check).

Frozen dataclasses (hashable: passed as static arguments to the jitted functions, one compile
per config and shapes). Units: metres, radians unless a field says otherwise. The paper states
the formulas (relevance softmax, support s_k > delta, w_k = alpha_k / trace(Sigma_k), PCA pose,
optional ICP) but no numbers for tau, delta or the photo check. Field docstrings give meaning,
unit and default; why a default is what it is, with its measurements: docs/decisions.md
(the "Grounding" entries). :class:`ExperimentalConfig` holds alternatives no config uses.
"""
from __future__ import annotations

import dataclasses

from jaxemg.config import require

DEFAULT_NEGATIVES: tuple[str, ...] = ("object", "things", "stuff", "texture")
"""Generic negative phrases e^-_j: LERF's canonical negatives (kerrj/lerf openclip_encoder.py;
LangSplat uses the same set). The paper says only "generic negative prompts"."""

RELEVANCE_MODES = ("softmax", "pairwise_min")


PLANAR_WEIGHTS = ("alpha", "alpha_trace")


@dataclasses.dataclass(frozen=True)
class PlanarConfig:
    """Planar-distractor (photo / tablet) rejection, :mod:`jaxemg.grounding.planar`."""

    enabled: bool = True
    """Run the check (False: never status 2)."""
    flat_ratio: float = 0.25
    """Flat if std_3 / std_2 < flat_ratio (principal standard deviations of the support means,
    std_1 >= std_2 >= std_3; dimensionless). Default 0.25."""
    max_thickness: float = 0.008
    """... and std_3 < max_thickness, m. Default 0.008 (8 mm)."""
    trim_keep: float = 0.95
    """The plane and the principal stds come from a trimmed PCA: the support's ``trim_keep``
    share of PCA weight (of opacity mass, with ``weights="alpha"``) nearest the plane, the plane
    fitted again ``trim_iterations`` times (1.0 = the plain PCA of the whole support). Default 0.95."""
    trim_iterations: int = 3
    """Plane fits after the first in the trimmed PCA (each keeps the mass nearest the last plane).
    Default 3."""
    max_depth: float = 0.11
    """... and flat only if the whole support lies within this of the (trimmed) plane, m (its
    ``depth_quantile`` of |distance|, opacity-weighted). Default 0.11."""
    depth_quantile: float = 0.99
    """Quantile of the |distance| that measures ``max_depth`` (not the maximum: one stray
    Gaussian must not make a display deep). Default 0.99."""
    min_tilt: float = 0.5236
    """... and the plane is display-like: its tilt from horizontal (angle between the plane
    normal and world z) >= min_tilt, rad. Default 0.5236 (30 deg: upright tablets, propped
    frames; a flat picture lying on the table is not rejected); 0 rejects any flat support."""
    context_margin: float = 0.05
    """Context region of the coplanar-panel diagnostics (``PlanarCheck.coplanar_*``): non-support
    Gaussians within (support in-plane radius + context_margin) of the support centre, measured
    in the plane, m (a tablet bezel / picture surround). Default 0.05."""
    context_depth: float = 0.03
    """... and within +-context_depth of the plane, m (the slab in which coplanarity is judged;
    the table top in front of an upright display crosses it only in a thin strip). Default 0.03."""
    band: float = 0.005
    """A context Gaussian is coplanar if its distance to the support plane is < band, m.
    Default 0.005 (the synthetic picture sits ~2 mm in front of its frame board)."""
    min_coplanar_fraction: float = 0.5
    """A coplanar panel: the coplanar fraction of the context's opacity mass >= this (used only
    with ``GroundingConfig.experimental.require_panel``). Default 0.5."""
    min_coplanar_mass: float = 5.0
    """... and the coplanar opacity mass (sum of alpha) >= this (a panel, not a few strays; used
    only with ``experimental.require_panel``). Default 5.0."""

    weights: str = "alpha"
    """Weights of the support PCA that measures flatness and thickness: "alpha" (opacity) or
    "alpha_trace" (the localization weights alpha / trace(Sigma)). Default "alpha"."""

    def validate(self) -> None:
        require(self.weights in PLANAR_WEIGHTS, f"planar.weights: expected one of {PLANAR_WEIGHTS}, got {self.weights!r}")
        for name in ("flat_ratio", "max_thickness", "context_margin", "context_depth", "band", "max_depth"):
            require(getattr(self, name) > 0, f"planar.{name} must be > 0")
        require(0 <= self.min_tilt <= 1.5708, "planar.min_tilt must be in [0, pi/2]")
        require(0 <= self.min_coplanar_fraction <= 1, "planar.min_coplanar_fraction must be in [0, 1]")
        require(0 < self.depth_quantile <= 1, "planar.depth_quantile must be in (0, 1]")
        require(0 < self.trim_keep <= 1, "planar.trim_keep must be in (0, 1]")
        require(self.trim_iterations >= 0, "planar.trim_iterations must be >= 0")
        require(self.min_coplanar_mass >= 0, "planar.min_coplanar_mass must be >= 0")


@dataclasses.dataclass(frozen=True)
class ExperimentalConfig:
    """Unvalidated alternatives to the default localization, kept for studies (and, for
    ``position``, as the paper's own estimator). No config or script sets them; the defaults
    are the measured path (docs/decisions.md, "Grounding: position")."""

    position: str = "box"
    """Target position estimator: "box" (default) = centre of the support's oriented bounding
    box (the PCA frame of step 4, extents from the support means); "mean" = the paper's
    weighted centroid sum w mu / sum w (w = alpha / trace Sigma)."""
    require_panel: bool = False
    """Reject a flat, tilted support as a display only inside a coplanar panel (condition 3 of
    :mod:`jaxemg.grounding.planar`, thresholds ``PlanarConfig.min_coplanar_*``). Default False:
    flat and tilted suffice."""

    def validate(self) -> None:
        require(self.position in ("box", "mean"),
                f"experimental.position: expected 'box' or 'mean', got {self.position!r}")


@dataclasses.dataclass(frozen=True)
class GroundingConfig:
    """Localization settings (:func:`jaxemg.grounding.localize.localize`)."""

    tau: float = 10.0
    """Softmax temperature (multiplies cosines; dimensionless). Default 10."""
    negatives: tuple[str, ...] = DEFAULT_NEGATIVES
    """Negative phrases; embedded by the caller's text encoder (oracle: ``text_embedding``)."""
    relevance_mode: str = "softmax"
    """"softmax": the paper's joint softmax over [positive, negatives], entry of the positive;
    "pairwise_min": LERF's min over j of softmax([positive, negative_j])_0."""
    delta: float = 0.5
    """Support threshold s_k > delta (relevance in [0, 1]). Default 0.5: the positive outweighs
    all negatives together."""
    min_support_count: int = 5
    """"Not found" if fewer support Gaussians (after the robust step). Default 5."""
    min_support_mass: float = 2.0
    """"Not found" if the support's opacity mass sum(alpha_k) is below this (dimensionless; the
    paper's weight sum(alpha/trace) has units 1/m^2, so it is not the threshold). Default 2.0."""
    mass_scale: float = 10.0
    """Confidence = mean_K(s_k) * (1 - exp(-sum_K(alpha_k) / mass_scale)) (0.63 of its maximum
    at mass_scale of opacity mass). Default 10.0."""
    outlier_radius: float | None = 0.15
    """Robust step: drop support Gaussians farther than this (m) from the coordinate-wise
    alpha-weighted median of the support, then recompute; None disables the step. Default 0.15
    (keeps a whole 30 cm object: the median is inside it)."""
    component_link: float | None = 0.03
    """After the robust step, split the support into spatial components (Gaussian centres closer
    than this, m, are linked) and drop the light ones (:mod:`jaxemg.grounding.components`);
    None disables it. Default 0.03."""
    component_min_fraction: float = 0.2
    """Keep components with at least this fraction of the heaviest one's alpha mass (an object
    cut in two by an occluder keeps both parts). Default 0.2."""
    component_capacity: int = 2048
    """Graph nodes (one per occupied 1.5 cm voxel of the support first, then its most opaque
    Gaussians; the rest join their nearest node; :mod:`jaxemg.grounding.components`). Memory
    and time grow with its square. Default 2048."""
    trace_eps: float = 1e-8
    """Added to trace(Sigma_k), m^2, so degenerate Gaussians get finite weights. Default 1e-8 (0.06 mm std)."""
    skew_eps: float = 0.1
    """PCA sign convention: an axis' sign follows its third central moment when
    |m3| >= skew_eps * std^3, else a fixed world reference direction (pose.py). Default 0.1."""
    icp_iterations: int = 20
    """Point-to-point ICP iterations (fixed, lax.fori_loop). Default 20."""
    icp_capacity: int = 256
    """Support Gaussians used by ICP (the top-weight ones; brute-force nearest neighbours). Default 256."""
    icp_max_distance: float | None = None
    """ICP correspondences farther than this (m) get weight 0; None (default) keeps all."""
    planar: PlanarConfig = PlanarConfig()
    """Planar-distractor check."""
    experimental: ExperimentalConfig = ExperimentalConfig()
    """Unvalidated alternatives (the paper's centroid, the panel requirement); defaults off."""
    num_candidates: int = 5
    """:func:`localize_candidates`: the support is split into at most this many spatial
    clusters (a real object and a photo of it both match the phrase); each is localized and
    checked on its own, and the found one with the most evidence wins. Default 5."""
    cluster_radius: float = 0.08
    """Cluster radius around a candidate's centre, m (candidates closer than this merge; an
    object larger than the ball is kept whole by ``cluster_link``). Default 0.08."""
    cluster_link: float | None = 0.03
    """If set, each candidate then grows by the support Gaussians connected to it (chains of
    centres closer than this, m; :func:`jaxemg.grounding.components.grow_connected`), so an
    object larger than the ball (a basket up to 34 x 24 cm) is not cut into parts; a grown
    candidate skips the robust step (``outlier_radius`` would cut its corners; the view plan
    still uses it). None = ``cluster_radius`` balls only. Default 0.03."""

    split_rejected: bool = True
    """:func:`localize_candidates` (with ``cluster_link``): a candidate rejected as planar that
    holds two or more connected parts (each >= ``split_mass``) is cut to its heaviest part and
    checked again; the other parts return to the rest. Default True."""
    split_mass: float = 10.0
    """Opacity mass sum(alpha) the second heaviest part needs for a split (a few stray
    Gaussians beside a display stay in its candidate). Default 10.0."""
    merge_behind: bool = True
    """:func:`localize_candidates` with camera centres: a candidate rejected as planar with a
    found or rejected candidate behind its plane (seen from the mean camera, ``merge_min_gap`` ..
    ``merge_max_gap`` behind, inside the rejected support's outline + ``merge_margin``) is
    localized again on the union of the two supports (:func:`jaxemg.grounding.localize.merge_behind`):
    low views of an open basket see its near wall (flat, upright, rejected as a display) and a
    scrap of its far wall as another candidate. Default True."""
    merge_min_gap: float = 0.05
    """Least distance behind the rejected plane, m (a display board's own edges reach ~5 cm).
    Default 0.05."""
    merge_max_gap: float = 0.40
    """Largest distance behind the rejected plane, m (the deepest container, 34 cm, fits).
    Default 0.40."""
    merge_margin: float = 0.02
    """Lateral slack beyond the rejected support's in-plane radius, m. Default 0.02."""
    merge_top_band: float = 0.06
    """The candidate behind must lie in the band seen over the rejected one's top edge: its
    2 % height quantile >= the rejected one's 98 % quantile - this, m. Default 0.06."""

    def validate(self) -> "GroundingConfig":
        require(self.tau > 0, "tau must be > 0")
        require(len(self.negatives) >= 1, "negatives must not be empty")
        require(self.relevance_mode in RELEVANCE_MODES,
                f"relevance_mode: expected one of {RELEVANCE_MODES}, got {self.relevance_mode!r}")
        require(0 <= self.delta < 1, "delta must be in [0, 1)")
        require(self.min_support_count >= 1, "min_support_count must be >= 1")
        require(self.min_support_mass >= 0 and self.mass_scale > 0,
                "min_support_mass must be >= 0 and mass_scale > 0")
        require(self.outlier_radius is None or self.outlier_radius > 0, "outlier_radius must be > 0 or None")
        require(self.component_link is None or self.component_link > 0, "component_link must be > 0 or None")
        require(0 <= self.component_min_fraction <= 1, "component_min_fraction must be in [0, 1]")
        require(self.component_capacity >= 1, "component_capacity must be >= 1")
        require(0 <= self.merge_min_gap < self.merge_max_gap and self.merge_margin >= 0 and self.merge_top_band >= 0,
                "merge_min_gap, merge_max_gap, merge_margin, merge_top_band: need 0 <= merge_min_gap < merge_max_gap, "
                "merge_margin >= 0 and merge_top_band >= 0")
        require(self.trace_eps > 0, "trace_eps must be > 0")
        require(self.skew_eps >= 0, "skew_eps must be >= 0")
        require(self.icp_iterations >= 0 and self.icp_capacity >= 3,
                "icp_iterations must be >= 0 and icp_capacity >= 3")
        require(self.num_candidates >= 1, "num_candidates must be >= 1")
        require(self.cluster_radius > 0, "cluster_radius must be > 0")
        require(self.cluster_link is None or self.cluster_link > 0, "cluster_link must be > 0 or None")
        require(self.split_mass >= 0, "split_mass must be >= 0")
        self.planar.validate()
        self.experimental.validate()
        return self


@dataclasses.dataclass(frozen=True)
class ViewPlanConfig:
    """Active view acquisition (paper, "Active View Acquisition"), :mod:`jaxemg.grounding.active_views`.

    J(v) = lambda_cov C_sem(v) + lambda_par C_par(v) - lambda_move C_move(v), every term
    normalized (``normalization``) over the still-available IK-feasible candidates. The paper gives the formula and
    "four images" but no weights, rings or tolerances (why the defaults: docs/decisions.md,
    "Grounding: view plan").
    Angles in degrees where the name says so, else radians; lengths in metres.
    """

    num_views: int = 4
    """K, views chosen greedily from the candidates (the paper collects four wrist images; the
    first image is an input here, so set 3 if it is to be one of the four)."""
    lambda_cov: float = 1.0
    """Weight of the normalized semantic coverage C_sem (ours: coverage is the point of moving)."""
    lambda_par: float = 1.0
    """Weight of the normalized complementarity C_par. Default 1.0 (equal to coverage)."""
    lambda_move: float = 0.2
    """Weight of the normalized joint-space motion C_move (ours: a tie-breaker that matters only
    between views of similar value; the paper's four-view motion takes 16 s in all). Default 0.2."""
    normalization: str = "max"
    """How each term is scaled to [0, 1] over the still-available feasible candidates (the paper:
    "the terms are normalized"): "max" divides by the largest value, "minmax" maps [min, max] to
    [0, 1]. Default "max"."""
    par_direction_weight: float = 0.5
    """C_par = w * min_s angle(d_v, d_s) / pi + (1 - w) * new-coverage fraction, with d the unit
    direction from the support centroid to the camera centre and s over the first view and the
    views chosen so far (module docstring). Default 0.5."""
    min_sem_coverage: float = 0.1
    """A candidate whose C_sem (raw fraction of support points visible) is below this is chosen
    only when no remaining feasible candidate reaches it (a view without the target adds nothing
    to grounding, whatever its other terms). Default 0.1."""
    azimuths_deg: tuple[float, ...] = (-40.0, -30.0, -20.0, -10.0, 0.0, 10.0, 20.0, 30.0, 40.0)
    """Candidate azimuths about world z through the support centroid, degrees, relative to the
    direction from the centroid towards the robot base (0 = the robot side). Default -40..40 in
    10 deg steps."""
    elevations_deg: tuple[float, ...] = (15.0, 20.0, 25.0, 30.0)
    """Candidate elevations above the horizontal plane through the centroid, degrees. Default
    15-30 in 5 deg steps (the "el15" grid: 9 x 4 x 3 = 108 poses)."""
    distances: tuple[float, ...] = (0.15, 0.25, 0.35)
    """Candidate camera distances from the centroid, m. Default 0.15, 0.25, 0.35."""
    support_capacity: int = 256
    """Fixed number of coarse-support points N_s (evenly subsampled in raster order if more). Default 256."""
    occluder_capacity: int = 2048
    """Fixed number of occluder points N_o from the first view's point map (evenly subsampled). Default 2048."""
    zbuffer_width: int = 32
    """Width of the coarse z-buffer grid of projected occluder points (height from the image's
    aspect ratio): coarse enough that the sampled occluder points leave few holes. Default 32."""
    depth_tol: float = 0.02
    """A support point is visible if its depth <= z-buffer depth + depth_tol + depth_rel_tol * z, m."""
    depth_rel_tol: float = 0.02
    """Relative part of the depth tolerance (per metre of depth)."""
    near: float = 0.05
    """Points closer than this to a candidate camera (z-depth, m) are not visible."""
    ik_pos_tol: float = 0.01
    """IK feasibility: camera position error < ik_pos_tol, m (1 cm)."""
    ik_rot_tol: float = 0.0873
    """IK feasibility: camera orientation error < ik_rot_tol, rad (5 deg)."""
    ik_random_seeds: int = 16
    """Random IK seeds added to the current configuration and ``ik_seeds``' eight fixed ones."""
    ik_iterations: int = 80
    """DLS iterations per seed (``solve_ik``'s default)."""

    def validate(self) -> "ViewPlanConfig":
        require(self.num_views >= 1, "num_views must be >= 1")
        require(min(self.lambda_cov, self.lambda_par, self.lambda_move) >= 0, "lambdas must be >= 0")
        require(self.normalization in ("max", "minmax"), "normalization must be 'max' or 'minmax'")
        require(0 <= self.par_direction_weight <= 1, "par_direction_weight must be in [0, 1]")
        require(0 <= self.min_sem_coverage <= 1, "min_sem_coverage must be in [0, 1]")
        require(len(self.azimuths_deg) >= 1 and len(self.elevations_deg) >= 1 and len(self.distances) >= 1,
                "azimuths_deg, elevations_deg and distances must not be empty")
        require(all(-90 < e < 90 for e in self.elevations_deg), "elevations_deg must be in (-90, 90)")
        require(all(d > 0 for d in self.distances), "distances must be > 0")
        require(self.support_capacity >= 1 and self.occluder_capacity >= 1, "capacities must be >= 1")
        require(self.zbuffer_width >= 1, "zbuffer_width must be >= 1")
        require(self.depth_tol >= 0 and self.depth_rel_tol >= 0 and self.near > 0,
                "depth_tol, depth_rel_tol must be >= 0 and near > 0")
        require(self.ik_pos_tol > 0 and self.ik_rot_tol > 0, "IK tolerances must be > 0")
        require(self.ik_random_seeds >= 0 and self.ik_iterations >= 1, "bad IK seed / iteration count")
        return self
