"""v2g.eval: the metrics of the paper's evaluation (section 4, appendices C and D).

Light dependencies only (torch, numpy, kornia, opencv); open3d is needed only for TSDF fusion and ICP (the
``eval`` extra) and imported lazily. ``import v2g`` does not import this subpackage.

- rendering: :func:`psnr`, :func:`ssim`, :class:`LPIPS` / :func:`load_lpips` (local weights only),
  :func:`rendering_metrics`;
- sparse / dense depth: :func:`sample_sparse_depth`, :func:`dense_depth_samples`,
  :func:`pooled_depth_metrics`, :func:`geo_avg`, :func:`add_geo_avg`;
- SfM-track reprojection: :func:`track_reprojection_error`, :func:`reprojection_summary`,
  :func:`shared_error_scale`, :func:`reprojection_heatmap`, :func:`save_png`;
- T&T F-score: :func:`tnt_fscore`, :func:`precision_recall_fscore`, :func:`voxel_downsample`,
  :func:`refine_alignment`, :func:`fuse_tsdf`, :func:`surface_fscore`;
- SfM track tables: :func:`track_visibility`, :func:`shared_observations`;
- tables: :func:`metrics_table`, :func:`write_metrics_table`.

See ``docs/evaluation.md`` for every definition and the choices made where the paper is vague.
"""

from __future__ import annotations

from v2g.eval.depth_metrics import (
    DEFAULT_KEEP_FRACTION,
    DEFAULT_MIN_OPACITY,
    DEPTH_METRICS,
    HIGHER_IS_BETTER,
    DepthSamples,
    GeoAvg,
    add_geo_avg,
    dense_depth_samples,
    depth_errors,
    geo_avg,
    intersect_valid,
    keep_nearest,
    pooled_depth_metrics,
    sample_sparse_depth,
)
from v2g.eval.fscore import (
    TNT_ICP_STAGES,
    FScore,
    crop_to_box,
    import_open3d,
    nearest_neighbor_distance,
    precision_recall_fscore,
    refine_alignment,
    tnt_fscore,
    transform_points,
    voxel_downsample,
)
from v2g.eval.image_metrics import SSIM_WINDOW, psnr, rendering_metrics, ssim
from v2g.eval.lpips import LPIPS, AlexNetFeatures, VGG16Features, load_lpips, load_lpips_or_reason
from v2g.eval.projection import backproject_points, inside_image, project_points, sample_bilinear
from v2g.eval.reprojection import (
    ReprojectionErrors,
    reprojection_heatmap,
    reprojection_summary,
    save_png,
    shared_error_scale,
    track_reprojection_error,
)
from v2g.eval.surface import fuse_tsdf, open3d_intrinsic, surface_fscore
from v2g.eval.table import format_cell, metrics_table, write_metrics_table
from v2g.eval.tracks import shared_observations, track_visibility

__all__ = [
    "DEFAULT_KEEP_FRACTION",
    "DEFAULT_MIN_OPACITY",
    "DEPTH_METRICS",
    "HIGHER_IS_BETTER",
    "LPIPS",
    "SSIM_WINDOW",
    "TNT_ICP_STAGES",
    "AlexNetFeatures",
    "DepthSamples",
    "FScore",
    "GeoAvg",
    "ReprojectionErrors",
    "VGG16Features",
    "add_geo_avg",
    "backproject_points",
    "crop_to_box",
    "dense_depth_samples",
    "depth_errors",
    "format_cell",
    "fuse_tsdf",
    "geo_avg",
    "import_open3d",
    "inside_image",
    "intersect_valid",
    "keep_nearest",
    "load_lpips",
    "load_lpips_or_reason",
    "metrics_table",
    "nearest_neighbor_distance",
    "open3d_intrinsic",
    "pooled_depth_metrics",
    "precision_recall_fscore",
    "project_points",
    "psnr",
    "refine_alignment",
    "rendering_metrics",
    "reprojection_heatmap",
    "reprojection_summary",
    "sample_bilinear",
    "sample_sparse_depth",
    "save_png",
    "shared_error_scale",
    "shared_observations",
    "ssim",
    "surface_fscore",
    "tnt_fscore",
    "track_reprojection_error",
    "track_visibility",
    "transform_points",
    "voxel_downsample",
    "write_metrics_table",
]
