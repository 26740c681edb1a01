"""Per-view 2D semantic features for semantic Gaussian splatting (no heavy imports at import).

Modules:
  types.py    FeatureMaps (CLIP map, DINO map, instance masks at a feature-map resolution) and
              the FeatureSource protocol every extractor implements (the simulation oracle here;
              real CLIP / DINOv2 / SAM extractors later).
  pooling.py  mask-aware average pooling (each mask's pixels get the mask's mean vector), the
              vectorised segment-sum version and a plain loop reference.
  oracle.py   OracleFeatures: CLIP/DINO-like maps derived from simulated segmentation, and
              text_embedding(class_name), the matching "text encoder" of the oracle.
  clip.py     CLIP ViT image + text towers (OpenAI / OpenCLIP architecture) as plain param
              pytrees, with MaskCLIP-style dense patch features.
  dinov2.py   DINOv2 ViT (registers, layer scale, SwiGLU optional), patch tokens + cls.
  weights.py  loaders of the published layouts (HF CLIPModel / Dinov2Model safetensors or .bin,
              OpenAI / open_clip state dicts) from a local path; never downloads.
  extract.py  extract(images, clip, dino, size) -> FeatureMaps with the real models, text_embed,
              and ModelFeatures (a FeatureSource).
"""
