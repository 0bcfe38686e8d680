"""v2g: Video-to-Geometry flow distillation for sparse-view 3D Gaussian Splatting.

The optical flow between restored video frames (the teacher) supervises the flow induced by rendered depth and known
cameras (the student). ``import v2g`` is light: it never imports adapters, the reference pipeline, diffusers,
transformers or gsplat.
"""

from __future__ import annotations

from v2g._version import __version__
from v2g.cache import TeacherCache, TeacherRecord
from v2g.cameras import Cameras
from v2g.config import V2GConfig
from v2g.errors import (
    ConfigError,
    DeviceError,
    InputError,
    MissingDependencyError,
    MissingWeightsError,
    ShapeError,
    V2GError,
)
from v2g.flow import DEFAULT_OCCLUSION_RTOL, geometry_induced_flow, pair_rays, pixel_grid, sample_at
from v2g.frames import check_restored_frames
from v2g.hookspecs import hookimpl, hookspec
from v2g.losses import reliability_weight, v2g_loss
from v2g.masks import forward_backward_cycle_error, teacher_reliability
from v2g.plugins import get_plugin_manager
from v2g.regularizer import RenderDepthFn, V2GOutput, V2GPair, V2GRegularizer
from v2g.schedule import cap_scale, warmup_weight
from v2g.teacher import DISTeacher, FlowTeacher, TorchFlowTeacher

__all__ = [
    "Cameras",
    "ConfigError",
    "DEFAULT_OCCLUSION_RTOL",
    "DISTeacher",
    "DeviceError",
    "FlowTeacher",
    "InputError",
    "MissingDependencyError",
    "MissingWeightsError",
    "RenderDepthFn",
    "ShapeError",
    "TeacherCache",
    "TeacherRecord",
    "TorchFlowTeacher",
    "V2GConfig",
    "V2GError",
    "V2GOutput",
    "V2GPair",
    "V2GRegularizer",
    "__version__",
    "cap_scale",
    "check_restored_frames",
    "forward_backward_cycle_error",
    "geometry_induced_flow",
    "get_plugin_manager",
    "hookimpl",
    "hookspec",
    "pair_rays",
    "pixel_grid",
    "reliability_weight",
    "sample_at",
    "teacher_reliability",
    "v2g_loss",
    "warmup_weight",
]
