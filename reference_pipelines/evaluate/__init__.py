"""Evaluate trained Gaussians on a dataset's test views (``bi-flowgs eval``; paper section 4, appendix C, D).

Everything is measured in the **dataset's own frame** (the frame of its ``sparse/0``): the pipeline trains on
a normalised copy of the scene, so rendered depths are mapped back with the run's :class:`SceneNormalization`
(RMSE and SqRel are then in dataset units; ratio metrics do not depend on it). Per method and test split:

- rendering: PSNR, SSIM and LPIPS from :mod:`v2g.eval` (LPIPS only from local weight files, else ``None``
  with the reason in ``lpips_unavailable``);
- sparse depth (appendix C): the SfM points projected into every test view, restricted to the points each view
  observes (its SfM tracks; stated in the output as ``"visibility": "tracks"``), intersection of the valid
  points across the compared methods, the nearest 85 % per view, pooled; the eight metrics flat in the result
  (``abs_rel`` ... ``delta3``, ``num_points``) and Geo. Avg against a named baseline when one is given;
- dense depth against ``depth_gt`` where the scene has it (``"dense"``, every valid pixel,
  ``keep_fraction=1``);
- SfM-track reprojection error: each test view is the source, its target the other test view sharing the most
  tracks (the same pairs for every method); per pair and pooled summaries, heat maps with one shared colour
  scale;
- optionally the T&T F-score of the Gaussian centres (``--tau``), against ``--gt-points`` or, on scenes with
  ``depth_gt``, the ground-truth depth of every view back-projected; similarity ICP when open3d is installed
  (else evaluated as aligned and labelled ``"icp": "none"`` with the reason in ``icp_unavailable``), scored by
  :func:`~.fscore.centres_fscore`, the bench's own.

A single run's evaluation intersects nothing (one method); the bench evaluates several methods together
through :func:`evaluate_methods`, which applies the intersection.

Modules: :mod:`.views` (the evaluated views and a model's renders), :mod:`.methods` (several methods at once, with
the intersection), :mod:`.fscore` (T&T F-scores), :mod:`.run` (one run folder, ``bi-flowgs eval``).
"""

from __future__ import annotations

from .fscore import (
    FScoreReference,
    centres_fscore,
    fscore_reference,
    gt_points_from_depth,
    model_fscores,
    read_points,
)
from .methods import (
    EVAL_COLUMNS,
    evaluate_methods,
    reprojection_errors,
    sparse_abs_rel,
    write_reprojection_maps,
)
from .run import evaluate_run
from .views import EvalScene, ViewRenders, render_views

__all__ = [
    "EVAL_COLUMNS",
    "EvalScene",
    "FScoreReference",
    "ViewRenders",
    "centres_fscore",
    "evaluate_methods",
    "evaluate_run",
    "fscore_reference",
    "gt_points_from_depth",
    "model_fscores",
    "read_points",
    "render_views",
    "reprojection_errors",
    "sparse_abs_rel",
    "write_reprojection_maps",
]
