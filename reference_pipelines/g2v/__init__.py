"""G2V: the flow-guided video restorer of Bi-FlowGS (paper section 3.2, appendix A) on diffusers' CogVideoX.

Importing this package is cheap: diffusers, transformers, accelerate and safetensors (the optional extra
``g2v``) are imported only by the functions that need them, which raise
:class:`v2g.errors.MissingDependencyError` naming ``pip install 'v2g[g2v]'`` when they are absent.

Modules:
    config:        :class:`G2VConfig` (architecture) and :class:`G2VTrainConfig` (the appendix's two-stage
        recipe).
    conditions:    the Flow-Geometry condition Q^F = [M^D, G^D, F_x, F_y] and endpoint correspondences.
    mono_depth:    the monocular-depth provider protocol and a transformers (Depth-Anything-style) provider.
    flow_encoder:  the FloVD-style multi-scale FlowEncoder.
    ref_attention: DINOv2 reference tokens, the flow-derived attention bias and the shared-projection
        cross-attention.
    blocks:        :class:`G2VBlock`, a ``CogVideoXBlock`` subclass swapped in place (no fork of diffusers).
    model:         :class:`G2VModel` (transformer + encoders), parameter groups per stage, checkpoints.
    data, build_dataset, train: the training-set format, its builder and the accelerate training entry point.
    pipeline:      DDIM + classifier-free-guidance sampling.
    restorer:      :class:`G2VRestorer`, the pipeline's ``Restorer`` protocol implementation.
"""

from __future__ import annotations

from .config import G2VConfig, G2VTrainConfig

__all__ = ["G2VConfig", "G2VTrainConfig"]
