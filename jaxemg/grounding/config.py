"""Typed configuration of Gaussian-level localization (relevance, support, pose, planar check).

Frozen dataclasses (hashable: passed as static arguments to the jitted functions, one compile
per config and shapes). Units: metres, radians unless a field says otherwise. The paper states
the formulas (relevance softmax, support s_k > delta, w_k = alpha_k / trace(Sigma_k), PCA pose,
optional ICP) but no numbers for tau, delta or the photo check; every default below says where
it comes from.
"""
from __future__ import annotations

import dataclasses

from jaxemg.config import require

DEFAULT_NEGATIVES: tuple[str, ...] = ("object", "things", "stuff", "texture")
"""Generic negative phrases e^-_j: LERF's canonical negatives (kerrj/lerf openclip_encoder.py;
LangSplat uses the same set). The paper says only "generic negative prompts"."""

RELEVANCE_MODES = ("softmax", "pairwise_min")


@dataclasses.dataclass(frozen=True)
class PlanarConfig:
    """Planar-distractor (photo / tablet) rejection, :mod:`jaxemg.grounding.planar`."""

    enabled: bool = True
    """Run the check (False: never status 2)."""
    flat_ratio: float = 0.15
    """Flat if std_3 / std_2 < flat_ratio (principal standard deviations of the support means,
    std_1 >= std_2 >= std_3). A picture's Gaussians lie on a plane up to fitting noise (ratio
    ~0.05); a banana or bottle on a table has std_3 / std_2 of 0.3-1 (it has height)."""
    max_thickness: float = 0.004
    """... and std_3 < max_thickness, m (a few mm: splat fitting noise on a flat screen is
    ~1-2 mm; a real 3 cm thick object seen only from above still has std_3 ~5 mm)."""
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

    def validate(self) -> None:
        for name in ("flat_ratio", "max_thickness", "context_margin", "context_depth", "band"):
            require(getattr(self, name) > 0, f"planar.{name} must be > 0")
        require(0 <= self.min_tilt <= 1.5708, "planar.min_tilt must be in [0, pi/2]")
        require(0 <= self.min_coplanar_fraction <= 1, "planar.min_coplanar_fraction must be in [0, 1]")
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
        require(self.trace_eps > 0, "trace_eps must be > 0")
        require(self.skew_eps >= 0, "skew_eps must be >= 0")
        require(self.icp_iterations >= 0 and self.icp_capacity >= 3,
                "icp_iterations must be >= 0 and icp_capacity >= 3")
        self.planar.validate()
        return self
