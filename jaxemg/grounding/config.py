"""Typed configuration of Gaussian-level localization (relevance, support, pose, planar check).

Frozen dataclasses (hashable: passed as static arguments to the jitted functions, one compile
per config and shapes). Units: metres, radians unless a field says otherwise. The paper states
the formulas (relevance softmax, support s_k > delta, w_k = alpha_k / trace(Sigma_k), PCA pose,
optional ICP) but no numbers for tau, delta or the photo check; every default below says where
it comes from.
"""
from __future__ import annotations

import dataclasses
import math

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
    std_1 >= std_2 >= std_3). A picture's Gaussians lie on a plane up to fitting noise; a banana
    or bottle on a table has std_3 / std_2 of 0.3-1 (it has height). Fitted photo displays
    (studies/grounding.py, 128 x 96, the picture 2 mm in front of its frame, both matching the
    phrase) measured 0.07-0.21, real targets 0.42-0.71."""
    max_thickness: float = 0.008
    """... and std_3 < max_thickness, m. Fitted photo displays measured std_3 = 3.1-4.7 mm (the
    frame/picture step and fitting noise), real targets 10-17 mm (synthetic unit tests: a
    banana-like surface 7 mm)."""
    trim_keep: float = 0.95
    """The plane and the principal stds come from a trimmed PCA: the support's ``trim_keep``
    share of PCA weight (of opacity mass, with ``weights="alpha"``) nearest the plane, the plane fitted again ``trim_iterations`` times
    (1.0 = the plain PCA of the whole support). A few support Gaussians far off a display's
    plane -- the table in front of its foot, whose fitted features blend into the picture's --
    made 4 of 50 fitted displays 10-14 mm "thick" in the plain PCA; trimmed, every display
    measured std_3 <= 4.8 mm and std_3 / std_2 <= 0.16, upright bottles and toys still >= 0.30
    (saved 128 x 96 fits, 2026-12-21, docs/results.md)."""
    trim_iterations: int = 3
    """Plane fits after the first in the trimmed PCA (each keeps the mass nearest the last plane)."""
    refit: bool = False
    """Fit the plane again to the support within ``inlier_band`` of the first fit (the dominant
    face) and require ``min_inlier_fraction`` of the mass on it. Off by default: within a 1 cm
    slab the refit's std_3 is at most ~6 mm whatever the object, and on saved 128 x 96 fits
    upright bottles and plush toys carried 78-86 % of their mass on their front face (a plush
    toy was rejected as a display), while it helped one photo display whose board edges made
    it 10 mm thick in the plain PCA."""
    inlier_band: float = 0.01
    """Half width of the slab around a plane whose support Gaussians are its inliers, m: the
    plane is fitted once to the whole support, then to its inliers (a display's front face
    without the board's edges), and the flatness is measured on that refit."""
    min_inlier_fraction: float = 0.8
    """... and flat only if the refitted plane's inliers carry at least this share of the
    support's opacity mass (a basket's floor or one wall alone does not)."""
    max_depth: float = 0.11
    """... and flat only if the whole support lies within this of the (trimmed) plane, m (its
    ``depth_quantile`` of |distance|, opacity-weighted). Saved 128 x 96 fits (2026-12-21, the
    trimmed plane): photo displays 0.1-8.9 cm (the foot and the table just in front of it
    match the phrase too), baskets seen from their side, whose near wall alone carries 95 % of
    the mass, 13-17 cm."""
    depth_quantile: float = 0.99
    """Quantile of the |distance| that measures ``max_depth`` (not the maximum: one stray
    Gaussian must not make a display deep)."""
    min_tilt: float = 0.5236
    """... and the plane is display-like: its tilt from horizontal (angle between the plane
    normal and world z) >= min_tilt, rad (30 deg: upright tablets, propped frames). A flat
    picture lying *on the table* is not rejected by default: geometry cannot tell it from a
    thin real object; set 0 to reject any coplanar flat support."""
    context_margin: float = 0.05
    """Context region: non-support Gaussians within (support in-plane radius + context_margin)
    of the support centre, measured in the plane, m (a tablet bezel / picture surround)."""
    context_depth: float = 0.03
    """... and within +-context_depth of the plane, m (the slab in which coplanarity is judged;
    the table top in front of an upright display crosses it only in a thin strip)."""
    band: float = 0.005
    """A context Gaussian is coplanar if its distance to the support plane is < band, m (the
    picture sits ~2 mm in front of the synthetic frame board)."""
    min_coplanar_fraction: float = 0.5
    """Display-like if the coplanar fraction of the context's opacity mass >= this."""
    min_coplanar_mass: float = 5.0
    """... and the coplanar opacity mass (sum of alpha) >= this (a panel, not a few strays)."""
    require_panel: bool = False
    """Reject only with a coplanar panel (condition 3). Off by default: a support that is flat
    to a few mm and upright is a picture whatever surrounds it (no real graspable target is
    4 mm thick and standing), and the display's frame often matches the phrase too (real CLIP
    scores the whole photographed tablet, so no non-target panel is left around the support)."""

    weights: str = "alpha"
    """Weights of the support PCA that measures flatness and thickness: "alpha" (opacity) or
    "alpha_trace" (the localization weights alpha / trace(Sigma)). With alpha / trace the many
    small opaque Gaussians of one textured surface own the PCA: a whole basket (walls and floor,
    one grown candidate) measured std_3 0.3-3.9 mm, flatness 0.01-0.15 and was rejected as a
    display in 8 of 11 saved 128 x 96 fits; a basket's near wall alone 5.8 mm / 0.19 ("alpha":
    10.5 mm / 0.32). A photo display goes 2.9 mm / 0.10 -> 5.5 mm / 0.16 with "alpha" (still
    rejected). Default "alpha" since 2026-12-20 (docs/results.md)."""

    def validate(self) -> None:
        require(self.weights in PLANAR_WEIGHTS, f"planar.weights: expected one of {PLANAR_WEIGHTS}, got {self.weights!r}")
        for name in ("flat_ratio", "max_thickness", "context_margin", "context_depth", "band", "inlier_band", "max_depth"):
            require(getattr(self, name) > 0, f"planar.{name} must be > 0")
        require(0 <= self.min_tilt <= 1.5708, "planar.min_tilt must be in [0, pi/2]")
        require(0 <= self.min_coplanar_fraction <= 1, "planar.min_coplanar_fraction must be in [0, 1]")
        require(0 <= self.min_inlier_fraction <= 1, "planar.min_inlier_fraction must be in [0, 1]")
        require(0 < self.depth_quantile <= 1, "planar.depth_quantile must be in (0, 1]")
        require(0 < self.trim_keep <= 1, "planar.trim_keep must be in (0, 1]")
        require(self.trim_iterations >= 0, "planar.trim_iterations must be >= 0")
        require(self.min_coplanar_mass >= 0, "planar.min_coplanar_mass must be >= 0")


@dataclasses.dataclass(frozen=True)
class GroundingConfig:
    """Localization settings (:func:`jaxemg.grounding.localize.localize`)."""

    tau: float = 10.0
    """Softmax temperature (multiplies cosines). The paper gives no value; 10 is LERF's /
    LangSplat's with the same four negatives and CLIP ViT-B/16 (Feature Splatting uses 20 with
    ViT-L/14 and min-max normalisation, which we do not do)."""
    negatives: tuple[str, ...] = DEFAULT_NEGATIVES
    """Negative phrases; embedded by the caller's text encoder (oracle: ``text_embedding``)."""
    relevance_mode: str = "softmax"
    """"softmax": the paper's joint softmax over [positive, negatives], entry of the positive;
    "pairwise_min": LERF's min over j of softmax([positive, negative_j])_0."""
    delta: float = 0.5
    """Support threshold s_k > delta. With the joint softmax the chance level is 1/(m+1) = 0.2;
    0.5 means the positive outweighs all negatives together (LERF/Feature Splatting threshold
    their relevancy at 0.5 as well)."""
    min_support_count: int = 5
    """"Not found" if fewer support Gaussians (after the robust step)."""
    min_support_mass: float = 2.0
    """"Not found" if the support's opacity mass sum(alpha_k) is below this (the paper's weight
    sum(alpha/trace) has units 1/m^2 and depends on the Gaussians' size, so it is not used as
    the threshold)."""
    mass_scale: float = 10.0
    """Confidence = mean_K(s_k) * (1 - exp(-sum_K(alpha_k) / mass_scale)): saturates at ~10
    fully opaque Gaussians' worth of support (0.63 of its maximum at mass_scale)."""
    outlier_radius: float | None = 0.15
    """Robust step: drop support Gaussians farther than this (m) from the coordinate-wise
    alpha-weighted median of the support, then recompute. 0.15 m keeps a whole 30 cm object (the
    median is inside it); None disables the step."""
    component_link: float | None = 0.03
    """After the robust step, split the support into spatial components (Gaussian centres closer
    than this, m, are linked) and drop the light ones (:mod:`jaxemg.grounding.components`);
    None disables it. 3 cm: a fitted surface at 128 x 96 has its centres ~1 cm apart, and a
    mug's rim 3 cm in front of a plush toy (clutter seed 4) stays a separate component."""
    component_min_fraction: float = 0.2
    """Keep components with at least this fraction of the heaviest one's alpha mass (an object
    cut in two by an occluder keeps both parts)."""
    component_capacity: int = 2048
    """Graph nodes (one per occupied 1.5 cm voxel of the support first, then its most opaque
    Gaussians; the rest join their nearest node; :mod:`jaxemg.grounding.components`). Memory
    and time grow with its square. 2048: a 34 x 24 cm basket at 128 x 96 has ~1,500-2,200
    support Gaussians; with 1024 nodes 2 of 22 saved basket fits still fell apart."""
    trace_eps: float = 1e-8
    """Added to trace(Sigma_k), m^2 (0.06 mm std), so degenerate Gaussians get finite weights."""
    skew_eps: float = 0.1
    """PCA sign convention: an axis' sign follows its third central moment when
    |m3| >= skew_eps * std^3, else a fixed world reference direction (pose.py)."""
    icp_iterations: int = 20
    """Point-to-point ICP iterations (fixed, lax.fori_loop)."""
    icp_capacity: int = 256
    """Support Gaussians used by ICP (the top-weight ones; brute-force nearest neighbours)."""
    icp_max_distance: float | None = None
    """ICP correspondences farther than this (m) get weight 0; None keeps all."""
    planar: PlanarConfig = PlanarConfig()
    """Planar-distractor check."""
    position: str = "box"
    """Target position estimator: "box" = centre of the support's oriented bounding box (the
    PCA frame of step 4, extents from the support means), "mean" = the paper's weighted centroid
    sum w mu / sum w (w = alpha / trace Sigma). Few wrist views all come from the robot side, so
    the near half of an object gets more and smaller Gaussians (larger w) than the far half and
    the centroid is pulled towards the cameras: measured 4-6 cm on a 18 cm book at 128 x 96
    (the centroid of the visible surface pixels themselves is 4 cm off), the box centre 0.8 cm."""
    completion: str = "symmetric"
    """With camera centres given (the pipeline passes its views'): "symmetric" = assume the
    hidden depth of a one-sided support equals its smaller visible cross extent and move the
    position away from the cameras by the missing half (:func:`jaxemg.grounding.localize.completion_shift`);
    "none" = the box centre of the visible support. Measured at 128 x 96 in clutter: a plush toy
    (10 cm deep) seen only from the front was 3-6 cm short of its centre without it."""
    num_candidates: int = 5
    """:func:`localize_candidates`: the support is split into at most this many spatial
    clusters (a real object and a photo of it both match the phrase); each is localized and
    checked on its own, and the most confident one that is not rejected wins. 5 (3 until
    2026-12-20): small stray clusters near the target took all 3 slots before the display's
    in 1 of 11 saved photo fits with basket targets (rejected 82 % -> 91 % with 5)."""
    cluster_radius: float = 0.08
    """Cluster radius around a candidate's centre, m (candidates closer than this merge; an
    object larger than the ball is kept whole by ``cluster_link``). 0.08 since 2026-12-21
    (0.12 before): with 0.12 a photo display standing <= 10 cm beside the target merged with
    it into one thick candidate the planar check could not reject (3-4 of 50 trials); on the
    saved 128 x 96 fits, 0.08 made the display its own, rejected candidate in 50 of 50
    (success 84 -> 92 %) and left single, clutter and heights unchanged or better
    (docs/results.md, "A smaller cluster radius")."""
    cluster_link: float | None = 0.03
    """If set, each candidate then grows by the support Gaussians connected to it (chains of
    centres closer than this, m; :func:`jaxemg.grounding.components.grow_connected`), so an
    object larger than the ball (a basket up to 34 x 24 cm) is not cut into parts; a grown
    candidate skips the robust step (``outlier_radius`` would cut its corners; the view plan
    still uses it). None = ``cluster_radius`` balls only. Default 3 cm since 2026-12-20: on 22 saved
    128 x 96 basket-target fits (single and clutter, 11 seeds each) success went from 1 of 22
    to 21 of 22 (with ``component_capacity`` 2048 and ``planar.weights`` "alpha";
    docs/results.md)."""

    split_rejected: bool = True
    """:func:`localize_candidates` (with ``cluster_link``): a candidate rejected as planar that
    holds two or more connected parts (each >= ``split_mass``) is cut to its heaviest part and
    checked again; the other parts return to the rest. Since 2026-12-21: a bottle standing
    3.7 cm beside its photo display, both in the display's plane, made one candidate with the
    display, flat to 4.5 mm, and the bottle was rejected with it (a saved 128 x 96 fit)."""
    split_mass: float = 10.0
    """Opacity mass sum(alpha) the second heaviest part needs for a split (a few stray
    Gaussians beside a display stay in its candidate)."""
    pick: str = "evidence"
    """:func:`localize_candidates`: which found candidate is chosen. "confidence" = the largest
    confidence (saturates at ~3 x mass_scale of support: two candidates of 130 and 900 alpha
    mass tie at 1.00); "evidence" (default since 2026-12-23) = the largest sum of s_k alpha_k
    over its support."""
    merge_behind: bool = True
    """:func:`localize_candidates` with camera centres: a candidate rejected as planar with a
    found or rejected candidate behind its plane (seen from the mean camera, ``merge_min_gap`` ..
    ``merge_max_gap`` behind, inside the rejected support's outline + ``merge_margin``) is
    localized again on the union of the two supports (:func:`jaxemg.grounding.localize.merge_behind`):
    low views of an open basket see its near wall (flat, upright, rejected as a display) and a
    scrap of its far wall as another candidate. Default since 2026-12-23 (with the el15 view
    grid, docs/results.md)."""
    merge_min_gap: float = 0.05
    """Least distance behind the rejected plane, m (a display board's own edges reach ~5 cm)."""
    merge_max_gap: float = 0.40
    """Largest distance behind the rejected plane, m (the deepest container, 34 cm, fits)."""
    merge_margin: float = 0.02
    """Lateral slack beyond the rejected support's in-plane radius, m."""
    merge_top_band: float = 0.06
    """The candidate behind must lie in the band seen over the rejected one's top edge: its
    2 % height quantile >= the rejected one's 98 % quantile - this, m. Without it, 6 of 50
    saved photo fits (the old 42-pose grid) merged their display with table scraps or a flat
    object 27 cm behind it (photo rejection 100 -> 88 %); the far walls of the three baskets
    it fixed lie 0.9-2.6 cm below their near wall's top. 0.04 until 2026-12-23; 0.06 on the
    el15 grid's 250 saved fits (50 photo, 150 clutter, 50 single / heights) changes one trial:
    a basket beside its photo (seed 16), whose far wall reaches lower, is found (1.2 cm)
    instead of rejected; every display stays rejected."""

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
        require(self.pick in ("confidence", "evidence"), f"pick: expected 'confidence' or 'evidence', got {self.pick!r}")
        require(0 <= self.merge_min_gap < self.merge_max_gap and self.merge_margin >= 0 and self.merge_top_band >= 0,
                "merge_min_gap, merge_max_gap, merge_margin, merge_top_band: need 0 <= merge_min_gap < merge_max_gap, "
                "merge_margin >= 0 and merge_top_band >= 0")
        require(self.trace_eps > 0, "trace_eps must be > 0")
        require(self.skew_eps >= 0, "skew_eps must be >= 0")
        require(self.icp_iterations >= 0 and self.icp_capacity >= 3,
                "icp_iterations must be >= 0 and icp_capacity >= 3")
        require(self.position in ("box", "mean"), f"position: expected 'box' or 'mean', got {self.position!r}")
        require(self.completion in ("symmetric", "none"),
                f"completion: expected 'symmetric' or 'none', got {self.completion!r}")
        require(self.num_candidates >= 1, "num_candidates must be >= 1")
        require(self.cluster_radius > 0, "cluster_radius must be > 0")
        require(self.cluster_link is None or self.cluster_link > 0, "cluster_link must be > 0 or None")
        require(self.split_mass >= 0, "split_mass must be >= 0")
        self.planar.validate()
        return self


@dataclasses.dataclass(frozen=True)
class ViewPlanConfig:
    """Active view acquisition (paper, "Active View Acquisition"), :mod:`jaxemg.grounding.active_views`.

    J(v) = lambda_cov C_sem(v) + lambda_par C_par(v) - lambda_move C_move(v), every term
    normalized (``normalization``) over the still-available IK-feasible candidates. The paper gives the formula and
    "four images" but no weights, rings or tolerances; every default says where it comes from.
    Angles in degrees where the name says so, else radians; lengths in metres.
    """

    num_views: int = 4
    """K, views chosen greedily from the candidates (the paper collects four wrist images; the
    first image is an input here, so set 3 if it is to be one of the four)."""
    lambda_cov: float = 1.0
    """Weight of the normalized semantic coverage C_sem (ours: coverage is the point of moving)."""
    lambda_par: float = 1.0
    """Weight of the normalized complementarity C_par (ours: equal to coverage. On ten 64x48
    oracle tabletop scenes (seeds 0-9, table 0.45 m, 6 distractors, stance 0.35 m behind the
    target), the mean union coverage of the true target by the 4 planned views was 0.888 / 0.912
    / 0.918 for lambda_par 0.5 / 1 / 2 with "max" normalization (0.861 / 0.884 / 0.905 with
    "minmax"), against 0.881 for 4 random feasible views)."""
    lambda_move: float = 0.2
    """Weight of the normalized joint-space motion C_move (ours: a tie-breaker that matters only
    between views of similar value; the paper's four-view motion takes 16 s in all)."""
    normalization: str = "max"
    """How each term is scaled to [0, 1] over the still-available feasible candidates (the paper:
    "the terms are normalized"): "max" divides by the largest value, "minmax" maps [min, max] to
    [0, 1]. Min-max stretches small spreads: when every candidate sees 80-100 % of the support,
    a 0.8 view scores 0 coverage and the plan clusters on the best-covering directions."""
    par_direction_weight: float = 0.5
    """C_par = w * min_s angle(d_v, d_s) / pi + (1 - w) * new-coverage fraction, with d the unit
    direction from the support centroid to the camera centre and s over the first view and the
    views chosen so far (module docstring)."""
    min_sem_coverage: float = 0.1
    """A candidate whose C_sem (raw fraction of support points visible) is below this is chosen
    only when no remaining feasible candidate reaches it (a view without the target adds nothing
    to grounding, whatever its other terms)."""
    azimuths_deg: tuple[float, ...] = (-40.0, -30.0, -20.0, -10.0, 0.0, 10.0, 20.0, 30.0, 40.0)
    """Candidate azimuths about world z through the support centroid, degrees, relative to the
    direction from the centroid towards the robot base (0 = the robot side; the 0.51 m arm cannot
    reach behind the object from a stance 0.35 m behind it, and nothing beyond +-40 deg was
    IK-feasible in studies/view_coverage.py's clutter scenes)."""
    elevations_deg: tuple[float, ...] = (15.0, 20.0, 25.0, 30.0)
    """Candidate elevations above the horizontal plane through the centroid, degrees.
    The "el15" grid (9 x 4 x 3 = 108 poses; default since 2026-12-23). Measured in
    studies/view_coverage.py's clutter scenes (docs/results.md, 2026-12-21): with the base
    0.35-0.45 m behind a target on the table, feasible poses lie at 5-30 deg; the earlier grid
    (7 azimuths -75..75 x 25/45/65 deg x 0.25/0.35 m) had a median of 0 feasible poses of 42 per
    scene, so its plan had no choice, while el15 leaves 6-81. El15's low views see only a
    basket's near wall, which ``GroundingConfig.merge_behind`` joins to the far wall."""
    distances: tuple[float, ...] = (0.15, 0.25, 0.35)
    """Candidate camera distances from the centroid, m (wrist-camera range, like
    :func:`jaxemg.sim.render.wrist_camera_poses`' 0.3-0.6 m, shortened to what the arm reaches;
    0.15-0.35 m were all feasible)."""
    min_height_above_top: float | None = None
    """If set (m): an IK-feasible candidate whose achieved camera centre lies lower than the
    coarse support's top (its highest point, world z) plus this counts as infeasible, unless
    no feasible candidate is that high (then all feasible ones stay). The filtered set is
    ``ViewPlan.candidates.feasible``, so the "random" view mode draws from it too. Why: views at
    or below a container's rim see only its near wall, which the planar check rejects as a
    display (docs/results.md, el15 / el25 grids: basket trials with two or more views within
    0.5 cm of the rim succeeded 3 of 9 times, with none 8 of 9). Measured with 0.02 on el15
    (50 clutter seeds): 3 of 4 basket failures fixed, but other baskets and two bananas got
    worse, and active views lost their lead over random ones. None: no filter (default)."""
    support_capacity: int = 256
    """Fixed number of coarse-support points N_s (evenly subsampled in raster order if more)."""
    occluder_capacity: int = 2048
    """Fixed number of occluder points N_o from the first view's point map (evenly subsampled)."""
    zbuffer_width: int = 32
    """Width of the coarse z-buffer grid of projected occluder points (height from the image's
    aspect ratio): coarse enough that the sampled occluder points leave few holes."""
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
        require(self.min_height_above_top is None or math.isfinite(self.min_height_above_top),
                f"min_height_above_top: expected None or a finite number of metres, got {self.min_height_above_top!r}")
        require(self.support_capacity >= 1 and self.occluder_capacity >= 1, "capacities must be >= 1")
        require(self.zbuffer_width >= 1, "zbuffer_width must be >= 1")
        require(self.depth_tol >= 0 and self.depth_rel_tol >= 0 and self.near > 0,
                "depth_tol, depth_rel_tol must be >= 0 and near > 0")
        require(self.ik_pos_tol > 0 and self.ik_rot_tol > 0, "IK tolerances must be > 0")
        require(self.ik_random_seeds >= 0 and self.ik_iterations >= 1, "bad IK seed / iteration count")
        return self
