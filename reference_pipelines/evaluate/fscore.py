"""T&T F-scores (appendix D): Gaussian centres and TSDF-fused rendered depth, against reference points.

Reference points come from ``--gt-points`` (a ``.npy`` (M, 3) or ``.ply`` file in the dataset's frame) or, on
scenes with ``depth_gt/`` (the demo scene), from the ground-truth depth of every view. Without either the
F-scores are reported unavailable, with that reason.

The threshold tau (``--tau``, dataset units) defaults to **two pixels' footprint at the median reference depth**:
``tau = 2 * median_z / median_fx`` over all the scene's cameras, z the camera depth of the reference points each
camera sees. T&T's thresholds (3 mm to 1 cm) are set for dense, full-resolution reconstructions of metric scenes; a
sparse-view model trained at a few hundred pixels cannot resolve finer than its pixels, and a pixel-relative rule
keeps the meaning at any scale and resolution. The paper's protocol then follows: the alignment (below), voxel
down-sampling at tau / 2, precision / recall / F at tau.

**Alignment.** The T&T toolbox refines a given registration by staged ICP with scaling, because its reference
clouds come from a laser scanner in another frame. A ``depth_gt`` reference is in the scene's own frame by
construction, and so is the model (the bench maps it back to the dataset frame), so there is nothing to register:
ICP could only fit the reconstruction's errors away (similarity ICP shrank a partial fused surface to 0.37 of its
size on the demo scene, and rigid ICP lowered a fused surface's F from 0.24 to 0.17). ``--fscore-icp`` chooses:
``auto`` (default: ``none`` for ``depth_gt``, ``similarity`` as the toolbox for ``--gt-points`` files), ``none``,
``rigid`` or ``similarity``. ICP needs open3d (the ``eval`` extra); without it the alignment stays the identity and
the result says so.

* **Gaussian centres** ("official" F-score): the model's centres in the dataset frame.
* **Surface**: every view of the scene (the paper renders "from normalized COLMAP views") is rendered, its depth
  where the opacity exceeds 0.05 fused into a TSDF at tau / 2 voxels (:func:`v2g.eval.fuse_tsdf`), the
  zero-crossing points scored. Fusion needs open3d; without it: unavailable.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

import v2g.eval as ve
from v2g.errors import ConfigError, MissingDependencyError

from ..data.scene import SceneData
from .views import EvalScene, render_views

__all__ = [
    "ICP_MODES",
    "FScoreReference",
    "centres_fscore",
    "default_tau",
    "fscore_cells",
    "fscore_reference",
    "gt_points_from_depth",
    "model_fscores",
    "read_points",
    "reference_summary",
]


@dataclass(frozen=True)
class FScoreReference:
    """Reference points of the F-scores and their threshold.

    Attributes:
        points: (M, 3) float64 reference points in the dataset frame.
        tau: the threshold in dataset units.
        source: where the points come from (``"depth_gt"`` or the file path), for reports.
        tau_rule: ``"given"`` or a description of the default rule with its inputs.
        icp: ``"none"``, ``"rigid"`` or ``"similarity"`` (see the module docstring).
    """

    points: Tensor
    tau: float
    source: str
    tau_rule: str
    icp: str = "none"

    def key(self) -> dict[str, Any]:
        """What determines the scores besides the model (for the bench's run cache)."""
        return {
            "tau": self.tau,
            "source": self.source,
            "num_points": int(self.points.shape[0]),
            "icp": self.icp,
        }


def _dataset_cameras(scene: SceneData) -> tuple[Tensor, Tensor]:
    """(N, 3, 3) K and (N, 4, 4) w2c of every view of ``scene`` in the dataset frame, float64."""
    w2c = scene.w2c.double()
    if scene.normalization is not None:
        w2c = scene.normalization.w2c_to_dataset(w2c)
    return scene.K.double(), w2c


def default_tau(scene: SceneData, points: Tensor) -> tuple[float, str]:
    """Two pixels' footprint at the median camera depth of ``points`` (see the module docstring).

    Args:
        scene: the scene (normalised or not); all its cameras are used.
        points: (M, 3) reference points in the dataset frame.

    Returns:
        ``(tau, rule)``: tau in dataset units and the rule with its inputs, for reports.

    Raises:
        ConfigError: no reference point lies in front of any camera inside its image.
    """
    K, w2c = _dataset_cameras(scene)
    uv, z = ve.project_points(points.double(), K, w2c)
    seen = ve.inside_image(uv, scene.height, scene.width) & (z > 0)
    if not bool(seen.any()):
        raise ConfigError(
            "bench F-score: no reference point projects into any camera of the scene; check that --gt-points "
            "is in the dataset's frame (that of sparse/0), or pass --tau.",
        )
    median_z = float(np.median(z[seen].numpy()))  # the midpoint median (torch's is the lower one)
    median_fx = float(np.median(K[:, 0, 0].numpy()))
    tau = 2.0 * median_z / median_fx
    return tau, f"2 x median depth {median_z:.4g} / median fx {median_fx:.4g} px"


ICP_MODES = ("auto", "none", "rigid", "similarity")


def gt_points_from_depth(scene: SceneData, stride: int = 2) -> Tensor:
    """(M, 3) dataset-frame points from every view's ``depth_gt`` (every ``stride``-th pixel), for F-scores.

    Raises:
        ConfigError: the scene has no ``depth_gt``.
    """
    if scene.depth_gt is None:
        raise ConfigError(
            f"the scene {scene.root} has no depth_gt/ to build reference points from; pass "
            "--gt-points FILE (.npy (M, 3) or .ply)."
        )
    h, w = scene.height, scene.width
    ys, xs = torch.meshgrid(torch.arange(0, h, stride), torch.arange(0, w, stride), indexing="ij")
    uv = torch.stack([xs.flatten() + 0.5, ys.flatten() + 0.5], -1).double()
    ev = EvalScene.from_scene(scene, list(range(len(scene))))
    d = ev.depth_gt[:, 0, ys.flatten(), xs.flatten()]  # type: ignore[index]
    pts = ve.backproject_points(uv.expand(len(scene), -1, -1), d, ev.K, ev.w2c)
    return pts[d > 0]


def read_points(path: Path) -> Tensor:
    """(M, 3) float64 points from a ``.npy`` (M, 3) array or a ``.ply`` (its vertex positions)."""
    if path.suffix == ".npy":
        return torch.from_numpy(np.load(path)).double().reshape(-1, 3)
    from ..gs.ply import read_ply

    return read_ply(path).means.detach().double()


def fscore_reference(
    scene: SceneData,
    *,
    gt_points: str | Path | None = None,
    tau: float | None = None,
    icp: str = "auto",
    stride: int = 2,
) -> FScoreReference | str:
    """The F-score reference of a bench scene, or the reason there is none.

    Args:
        scene: the scene.
        gt_points: reference points file (``.npy`` (M, 3) or ``.ply``, dataset frame); default: the scene's
            ``depth_gt`` back-projected (every ``stride``-th pixel of every view).
        tau: the threshold in dataset units; default :func:`default_tau`.
        icp: one of :data:`ICP_MODES` (``auto``: ``none`` for ``depth_gt``, ``similarity`` for a file).
        stride: pixel stride of the ``depth_gt`` points.

    Returns:
        :class:`FScoreReference`, or a sentence saying why no F-score can be computed.

    Raises:
        ConfigError: ``tau <= 0``, an unknown ``icp``, an unreadable or empty points file.
    """
    if tau is not None and not tau > 0:
        raise ConfigError(f"--tau: expected a positive threshold in dataset units, got {tau}.", actual=tau)
    if icp not in ICP_MODES:
        raise ConfigError(
            f"--fscore-icp: expected one of {ICP_MODES}, got {icp!r}.", expected=ICP_MODES, actual=icp
        )
    if gt_points is not None:
        path = Path(gt_points)
        if not path.is_file():
            raise ConfigError(f"--gt-points: {path} is not a file.", actual=str(path))
        points, source = read_points(path), str(path)
        if points.shape[0] == 0 or not bool(torch.isfinite(points).all()):
            raise ConfigError(f"--gt-points: {path} holds no points or non-finite values.", actual=str(path))
    elif scene.depth_gt is not None:
        points, source = gt_points_from_depth(scene, stride=stride), "depth_gt"
    else:
        return "no reference points: the scene has no depth_gt/ and no --gt-points FILE was given"
    rule = "given"
    if tau is None:
        tau, rule = default_tau(scene, points)
    if icp == "auto":
        icp = "none" if source == "depth_gt" else "similarity"
    return FScoreReference(points.double(), float(tau), source, rule, icp)


def _alignment(reference: FScoreReference) -> tuple[bool, dict[str, str], str | None]:
    """``(run ICP, the result's "icp" note, why open3d is missing or None)`` for ``reference.icp``."""
    try:
        ve.import_open3d()
        missing = None
    except MissingDependencyError as e:
        missing = str(e)
    if reference.icp == "none":
        return False, {"icp": "none (the reference is in the model's frame)"}, missing
    if missing is None:
        return True, {"icp": reference.icp}, None
    return False, {"icp": "none", "icp_unavailable": missing}, missing


def centres_fscore(model: Any, scene: SceneData, reference: FScoreReference) -> dict[str, Any]:
    """The "official" T&T F-score of a model's Gaussian centres (dataset frame) against ``reference``.

    Non-finite centres (diverged Gaussians render nothing) are left out and counted. ICP follows
    ``reference.icp``; without open3d the centres are scored as aligned and the result says why.

    Args:
        model: a :class:`~..gs.gaussians.GaussianModel` in the run's normalised frame.
        scene: the run's (normalised) scene.
        reference: :func:`fscore_reference` (or an :class:`FScoreReference` built by the caller).

    Returns:
        ``{precision, recall, fscore, tau, num_pred, num_gt, icp (the alignment used)[, icp_unavailable],
        nonfinite_centres}``.
    """
    from ..loop.corefine import dataset_frame_model

    icp, note, _ = _alignment(reference)
    means = dataset_frame_model(model, scene).means.detach().double().cpu()
    finite = torch.isfinite(means).all(dim=1)  # a non-finite centre renders nothing; count it, score the rest
    scaling = reference.icp == "similarity"
    res = ve.tnt_fscore(means[finite], reference.points, reference.tau, icp=icp, with_scaling=scaling)
    return {**res.as_dict(), **note, "nonfinite_centres": int((~finite).sum())}


def model_fscores(trainer: Any, scene: SceneData, reference: FScoreReference) -> dict[str, Any]:
    """Both F-scores of a trained model (the bench's).

    Args:
        trainer: a :class:`~..gs.trainer.SceneTrainer` (its model and ``render_chunked``).
        scene: the run's (normalised) scene.
        reference: :func:`fscore_reference`.

    Returns:
        ``{"gaussians": :func:`centres_fscore`, "surface": the same keys (without ``nonfinite_centres``), or
        {"unavailable": reason}}``.
    """
    icp, note, missing = _alignment(reference)
    out: dict[str, Any] = {"gaussians": centres_fscore(trainer.model, scene, reference)}
    if missing is not None:
        out["surface"] = {"unavailable": f"TSDF fusion needs open3d: {missing}"}
        return out
    views = list(range(len(scene)))
    r = render_views(trainer, scene, views)
    K, w2c = _dataset_cameras(scene)
    points = ve.fuse_tsdf(r.depth, K, w2c, voxel_length=0.5 * reference.tau, alpha=r.alpha)
    scaling = reference.icp == "similarity"
    surface = ve.tnt_fscore(points, reference.points, reference.tau, icp=icp, with_scaling=scaling)
    out["surface"] = {**surface.as_dict(), **note}
    return out


def fscore_cells(fscores: dict[str, Any]) -> dict[str, float | None]:
    """The table cells ``{"fscore_gaussians", "fscore_surface"}`` (F in [0, 1]; None when unavailable)."""
    cells: dict[str, float | None] = {}
    for kind in ("gaussians", "surface"):
        f = fscores.get(kind, {})
        cells[f"fscore_{kind}"] = float(f["fscore"]) if "fscore" in f else None
    return cells


def reference_summary(reference: FScoreReference | str) -> str:
    """One sentence for reports."""
    if isinstance(reference, str):
        return f"F-scores n/a: {reference}."
    return (
        f"F-scores (T&T, appendix D) at tau = {reference.tau:.4g} dataset units ({reference.tau_rule}) against "
        f"{reference.points.shape[0]} reference points from {reference.source}; voxels tau / 2; alignment: "
        f"{'as given (same frame)' if reference.icp == 'none' else reference.icp + ' ICP (T&T stages)'}."
    )
