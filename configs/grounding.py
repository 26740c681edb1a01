"""Localization settings (jaxemg.grounding.config.GroundingConfig): the documented defaults.

Override fields with ``jaxemg.config.apply_overrides(CONFIG, ["delta=0.6", "planar.band=0.004"])``.
"""
from jaxemg.grounding.config import GroundingConfig

CONFIG = GroundingConfig().validate()
