"""Tanks-and-Temples F-score (appendix D): alignment refinement, voxel down-sampling, precision, recall, F.

Protocol (the official T&T toolbox, which the paper follows):

1. optional crop of both clouds to an axis-aligned box (the T&T crop files are polygons; crop before calling
   if you have one);
2. alignment refinement by ICP in three point-to-point stages (the paper's "three iterations", the toolbox's
   "registration refinement in 3 iterations"): voxel ``tau`` / max distance ``80 tau``, voxel ``tau/2`` /
   ``20 tau``, no down-sampling / ``2 tau``; 20 ICP iterations each, with scale estimation as in the toolbox
   (:func:`refine_alignment`, needs open3d);
3. voxel down-sampling of both clouds at ``tau / 2`` (:func:`voxel_downsample`, plain torch);
4. ``P = mean_{x^ in X^} [min_x ||x^ - x|| < tau]``, ``R = mean_{x in X} [min_x^ ||x - x^|| < tau]``,
   ``F = 2PR / (P + R)`` (0 when ``P + R = 0``) (:func:`precision_recall_fscore`).

Only step 2 needs open3d (the ``eval`` extra); steps 1, 3 and 4 run on torch alone, and open3d's KD-tree is
used for the nearest-neighbour distances when it is installed and the clouds are large.

Convention:
    point clouds ``(N, 3)`` in world units (the unit of ``tau``); transforms ``(4, 4)`` act on column vectors
    ``x' = T x`` and map the prediction onto the reference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import torch

from v2g.errors import ConfigError, MissingDependencyError, ShapeError

__all__ = [
    "TNT_ICP_STAGES",
    "FScore",
    "crop_to_box",
    "import_open3d",
    "nearest_neighbor_distance",
    "precision_recall_fscore",
    "refine_alignment",
    "tnt_fscore",
    "transform_points",
    "voxel_downsample",
]

#: T&T's refinement stages: (voxel size / tau or None, max correspondence distance / tau, ICP iterations).
TNT_ICP_STAGES: tuple[tuple[float | None, float, int], ...] = (
    (1.0, 80.0, 20),
    (0.5, 20.0, 20),
    (None, 2.0, 20),
)

Backend = Literal["auto", "torch", "open3d"]

_OPEN3D_HINT = (
    "pip install open3d-cpu (Linux x86_64, 105 MB; needs the system library libusb-1.0-0, e.g. "
    "apt-get install libusb-1.0-0) or pip install open3d (other platforms), or the v2g 'eval' extra"
)


def import_open3d() -> Any:
    """Import open3d (the ``eval`` extra), or raise a :class:`~v2g.errors.MissingDependencyError` saying how.

    Returns:
        The ``open3d`` module.

    Raises:
        MissingDependencyError: open3d is not installed or does not load (e.g. a missing system library).
    """
    try:
        import open3d
    except (ImportError, OSError) as exc:
        raise MissingDependencyError(
            f"this step (TSDF fusion / ICP) needs open3d, which could not be imported ({exc}); {_OPEN3D_HINT}"
        ) from exc
    return open3d


def _check_points(name: str, p: torch.Tensor, allow_empty: bool = True) -> torch.Tensor:
    if not isinstance(p, torch.Tensor):
        p = torch.as_tensor(np.asarray(p))
    if p.ndim != 2 or p.shape[1] != 3:
        raise ShapeError(
            f"{name} must be an (N, 3) point cloud, got {tuple(p.shape)}", expected="(N, 3)", actual=p.shape
        )
    if not allow_empty and p.shape[0] == 0:
        raise ShapeError(f"{name} is empty; the reference cloud needs at least one point", actual=p.shape)
    p = p.detach().to("cpu", torch.float64)
    finite = torch.isfinite(p).all(dim=1)
    if not bool(finite.all()):
        raise ShapeError(
            f"{name} has {int((~finite).sum())} of {p.shape[0]} points with a non-finite coordinate; drop them "
            f"first (e.g. points[torch.isfinite(points).all(1)]) and report how many.",
            actual=int((~finite).sum()),
        )
    return p


def transform_points(points: torch.Tensor, transform: torch.Tensor | np.ndarray) -> torch.Tensor:
    """Apply a ``(4, 4)`` similarity/rigid transform to ``(N, 3)`` points (``x' = T x``, float64)."""
    p = _check_points("points", points)
    T = torch.as_tensor(np.asarray(transform), dtype=torch.float64)
    if T.shape != (4, 4):
        raise ShapeError(f"transform must be (4, 4), got {tuple(T.shape)}", expected=(4, 4), actual=T.shape)
    return p @ T[:3, :3].T + T[:3, 3]


def crop_to_box(
    points: torch.Tensor, box_min: torch.Tensor | tuple, box_max: torch.Tensor | tuple
) -> torch.Tensor:
    """Keep the points inside an axis-aligned box (inclusive bounds).

    Args:
        points: ``(N, 3)``.
        box_min: ``(3,)`` lower corner.
        box_max: ``(3,)`` upper corner.

    Returns:
        ``(M, 3)`` float64.
    """
    p = _check_points("points", points)
    lo = torch.as_tensor(box_min, dtype=torch.float64)
    hi = torch.as_tensor(box_max, dtype=torch.float64)
    return p[((p >= lo) & (p <= hi)).all(dim=1)]


def voxel_downsample(points: torch.Tensor, voxel_size: float) -> torch.Tensor:
    """Replace the points of each occupied voxel by their centroid (open3d's ``voxel_down_sample`` rule).

    The grid is anchored like open3d's: ``index = floor((p - (min(p) - voxel_size / 2)) / voxel_size)``, so
    the two give the same point set (in a different order: ours is sorted by voxel index).

    Args:
        points: ``(N, 3)``.
        voxel_size: edge length ``> 0`` (appendix D: ``tau / 2``).

    Returns:
        ``(M, 3)`` float64, ``M <= N``.

    Raises:
        ConfigError: ``voxel_size <= 0``.
    """
    if not voxel_size > 0:
        raise ConfigError(f"voxel_size must be > 0, got {voxel_size}", expected="> 0", actual=voxel_size)
    p = _check_points("points", points)
    if p.shape[0] == 0:
        return p
    origin = p.min(dim=0).values - 0.5 * voxel_size
    idx = torch.floor((p - origin) / voxel_size).to(torch.long)
    _, inverse, counts = torch.unique(idx, dim=0, return_inverse=True, return_counts=True)
    sums = torch.zeros(counts.shape[0], 3, dtype=torch.float64).index_add_(0, inverse, p)
    return sums / counts[:, None].to(torch.float64)


def nearest_neighbor_distance(
    query: torch.Tensor,
    reference: torch.Tensor,
    *,
    max_distance: float | None = None,
    backend: Backend = "auto",
    chunk: int = 2048,
) -> torch.Tensor:
    """Euclidean distance from every query point to its nearest reference point (exact).

    Args:
        query: ``(N, 3)``.
        reference: ``(M, 3)``, ``M >= 1``.
        max_distance: if given, distances ``>= max_distance`` are returned as ``+inf`` (all that precision and
            recall need); the torch backend then uses a uniform grid of cell ``max_distance`` and only
            compares points in neighbouring cells (fast for any cloud size), instead of brute force.
        backend: ``"torch"`` (the grid with ``max_distance``, else a brute force, ``O(N M)``), ``"open3d"``
            (KD-tree, the fastest: about 0.6 s against 2.3 to 4.4 s for the torch grid at 50k x 50k points on
            2 shared cores), or ``"auto"`` (open3d when installed and ``N M > 2e7``, else torch).
        chunk: query rows per brute-force block (capped so a block stays under about 256 MB).

    Returns:
        ``(N,)`` float64 distances.

    Raises:
        ShapeError: bad shapes or an empty reference.
        ConfigError: unknown backend or ``max_distance <= 0``.
        MissingDependencyError: ``backend="open3d"`` without open3d.
    """
    q = _check_points("query", query)
    r = _check_points("reference", reference, allow_empty=False)
    if max_distance is not None and not max_distance > 0:
        raise ConfigError(
            f"max_distance must be > 0, got {max_distance}", expected="> 0", actual=max_distance
        )
    if backend == "auto":
        backend = "torch"
        if q.shape[0] * r.shape[0] > 2e7:
            try:
                import_open3d()
                backend = "open3d"
            except MissingDependencyError:
                pass
    if backend == "open3d":
        o3d = import_open3d()
        pq = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(q.numpy()))
        pr = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(r.numpy()))
        out = torch.from_numpy(np.asarray(pq.compute_point_cloud_distance(pr), dtype=np.float64))
    elif backend != "torch":
        raise ConfigError(f"backend must be 'auto', 'torch' or 'open3d', got {backend!r}")
    elif max_distance is not None:
        out = _grid_nearest(q, r, float(max_distance))
    else:
        out = _brute_nearest(q, r, chunk)
    if max_distance is not None:
        out = torch.where(out < max_distance, out, torch.full_like(out, math.inf))
    return out


def _brute_nearest(q: torch.Tensor, r: torch.Tensor, chunk: int) -> torch.Tensor:
    out = torch.empty(q.shape[0], dtype=torch.float64)
    r_sq = r.square().sum(dim=1)
    chunk = max(1, min(chunk, (1 << 25) // r.shape[0]))
    for s in range(0, q.shape[0], chunk):
        qb = q[s : s + chunk]
        # |q - r|^2 = |q|^2 - 2 q.r + |r|^2 in float64; clamp the tiny negative rounding residue.
        d2 = qb.square().sum(dim=1, keepdim=True) - 2.0 * qb @ r.T + r_sq[None]
        out[s : s + chunk] = d2.min(dim=1).values.clamp(min=0).sqrt()
    return out


def _grid_nearest(q: torch.Tensor, r: torch.Tensor, radius: float, budget: int = 1 << 22) -> torch.Tensor:
    """Exact nearest distance where it is below ``radius`` (+inf elsewhere), on a grid of cell ``radius``.

    A reference point closer than ``radius`` to a query lies in the query's cell or one of its 26 neighbours,
    so only those cells are searched; pairs are generated in blocks of at most ``budget``.
    """
    best = torch.full((q.shape[0],), math.inf, dtype=torch.float64)
    if q.shape[0] == 0:
        return best
    origin = torch.minimum(q.min(dim=0).values, r.min(dim=0).values)
    qc = torch.floor((q - origin) / radius).to(torch.long) + 1  # +1: the -1 neighbour stays >= 0
    rc = torch.floor((r - origin) / radius).to(torch.long) + 1
    dims = torch.maximum(qc.max(dim=0).values, rc.max(dim=0).values) + 2
    if float(dims[0]) * float(dims[1]) * float(dims[2]) >= 2.0**62:  # cell keys would overflow int64
        d = _brute_nearest(q, r, 2048)
        return torch.where(d < radius, d, best)

    def key(c: torch.Tensor) -> torch.Tensor:
        return (c[:, 0] * dims[1] + c[:, 1]) * dims[2] + c[:, 2]

    r_key, order = torch.sort(key(rc))
    r_sorted = r[order]
    offsets = torch.stack(torch.meshgrid(*[torch.arange(-1, 2)] * 3, indexing="ij"), dim=-1).reshape(-1, 3)
    # One search over all (query, neighbour cell) pairs: row i * 27 + o is query i's o-th neighbour cell.
    k = key((qc[:, None, :] + offsets[None]).reshape(-1, 3))
    owner = torch.arange(q.shape[0]).repeat_interleave(offsets.shape[0])
    lo = torch.searchsorted(r_key, k, side="left")
    counts = torch.searchsorted(r_key, k, side="right") - lo
    ends = torch.cumsum(counts, dim=0)
    start, n_rows = 0, k.shape[0]
    while start < n_rows:
        # the largest block of rows whose candidate pairs fit the budget (at least one row)
        base = int(ends[start - 1]) if start > 0 else 0
        stop = int(torch.searchsorted(ends, torch.tensor(base + budget), side="right"))
        stop = min(max(stop, start + 1), n_rows)
        c = counts[start:stop]
        total = int(ends[stop - 1]) - base
        if total > 0:
            rows = torch.repeat_interleave(torch.arange(start, stop), c)
            first = torch.cumsum(c, dim=0) - c  # exclusive prefix sum within the block
            ri = lo[rows] + torch.arange(total) - torch.repeat_interleave(first, c)
            qi = owner[rows]
            d = (q[qi] - r_sorted[ri]).square().sum(dim=1).sqrt()
            best.scatter_reduce_(0, qi, d, reduce="amin")
        start = stop
    return torch.where(best < radius, best, torch.full_like(best, math.inf))


@dataclass(frozen=True)
class FScore:
    """Precision, recall and F-score at ``tau`` (fractions in [0, 1]; times 100 for the paper's percent).

    Attributes:
        precision: fraction of (down-sampled) predicted points within ``tau`` of the reference.
        recall: fraction of (down-sampled) reference points within ``tau`` of the prediction.
        fscore: ``2PR / (P + R)``, 0 when both are 0.
        tau: the threshold, in world units.
        num_pred: predicted points after down-sampling.
        num_gt: reference points after down-sampling.
        transform: ``(4, 4)`` alignment applied to the prediction (identity without ICP).
    """

    precision: float
    recall: float
    fscore: float
    tau: float
    num_pred: int
    num_gt: int
    transform: np.ndarray = field(default_factory=lambda: np.eye(4))

    def as_dict(self) -> dict[str, float]:
        """``{"precision", "recall", "fscore", "tau", "num_pred", "num_gt"}`` (no transform), for JSON."""
        return {
            "precision": self.precision,
            "recall": self.recall,
            "fscore": self.fscore,
            "tau": self.tau,
            "num_pred": self.num_pred,
            "num_gt": self.num_gt,
        }


def precision_recall_fscore(
    pred: torch.Tensor,
    gt: torch.Tensor,
    tau: float,
    *,
    voxel_size: float | None = None,
    backend: Backend = "auto",
) -> FScore:
    """Appendix D steps 3-4 on already aligned clouds.

    Args:
        pred: ``(N, 3)`` predicted points (Gaussian centres or fused surface points), aligned to ``gt``.
        gt: ``(M, 3)`` reference points, ``M >= 1``.
        tau: distance threshold ``> 0`` (strict: a point at exactly ``tau`` does not count, as in the
            toolbox).
        voxel_size: down-sampling voxel; ``None`` = ``tau / 2`` (the paper), ``0`` = no down-sampling.
        backend: nearest-neighbour backend (:func:`nearest_neighbor_distance`).

    Returns:
        :class:`FScore`. An empty prediction gives P = R = F = 0.

    Raises:
        ConfigError: ``tau <= 0`` or ``voxel_size < 0``.
        ShapeError: bad shapes or an empty ``gt``.
    """
    if not tau > 0:
        raise ConfigError(f"tau must be > 0, got {tau}", expected="> 0", actual=tau)
    vs = 0.5 * tau if voxel_size is None else float(voxel_size)
    if vs < 0:
        raise ConfigError(
            f"voxel_size must be >= 0 (0 = no down-sampling), got {voxel_size}", actual=voxel_size
        )
    p = _check_points("pred", pred)
    g = _check_points("gt", gt, allow_empty=False)
    if vs > 0:
        p, g = voxel_downsample(p, vs), voxel_downsample(g, vs)
    if p.shape[0] == 0:
        return FScore(0.0, 0.0, 0.0, float(tau), 0, int(g.shape[0]))
    d_pg = nearest_neighbor_distance(p, g, max_distance=tau, backend=backend)
    d_gp = nearest_neighbor_distance(g, p, max_distance=tau, backend=backend)
    precision = (d_pg < tau).to(torch.float64).mean().item()
    recall = (d_gp < tau).to(torch.float64).mean().item()
    f = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return FScore(precision, recall, f, float(tau), int(p.shape[0]), int(g.shape[0]))


def refine_alignment(
    pred: torch.Tensor,
    gt: torch.Tensor,
    tau: float,
    *,
    init: torch.Tensor | np.ndarray | None = None,
    stages: tuple[tuple[float | None, float, int], ...] = TNT_ICP_STAGES,
    with_scaling: bool = True,
) -> np.ndarray:
    """Refine the prediction-to-reference alignment by staged point-to-point ICP (open3d), as T&T does.

    Args:
        pred: ``(N, 3)`` predicted points.
        gt: ``(M, 3)`` reference points.
        tau: the F-score threshold; stage parameters are multiples of it.
        init: initial ``(4, 4)`` transform (identity when the prediction is already in the reference frame, as
            for scenes whose cameras share the ground truth's frame).
        stages: ``(voxel / tau or None, max correspondence distance / tau, iterations)`` per stage
            (default :data:`TNT_ICP_STAGES`).
        with_scaling: estimate a similarity (scale too), as the toolbox does; ``False`` for a rigid refinement
            when the metric scale is known and should be judged.

    Returns:
        ``(4, 4)`` float64 transform mapping ``pred`` onto ``gt``.

    Raises:
        MissingDependencyError: open3d is not installed.
        ConfigError: ``tau <= 0``.
    """
    if not tau > 0:
        raise ConfigError(f"tau must be > 0, got {tau}", expected="> 0", actual=tau)
    o3d = import_open3d()
    reg = o3d.pipelines.registration
    p = _check_points("pred", pred, allow_empty=False)
    g = _check_points("gt", gt, allow_empty=False)
    T = np.eye(4) if init is None else np.asarray(init, dtype=np.float64).copy()
    for voxel, max_dist, iters in stages:
        ps, gs = (
            (p, g) if voxel is None else (voxel_downsample(p, voxel * tau), voxel_downsample(g, voxel * tau))
        )
        src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(transform_points(ps, T).numpy()))
        dst = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(gs.numpy()))
        result = reg.registration_icp(
            src,
            dst,
            max_dist * tau,
            np.eye(4),
            reg.TransformationEstimationPointToPoint(with_scaling),
            reg.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=int(iters)),
        )
        T = np.asarray(result.transformation, dtype=np.float64) @ T
    return T


def tnt_fscore(
    pred: torch.Tensor,
    gt: torch.Tensor,
    tau: float,
    *,
    icp: bool = True,
    init: torch.Tensor | np.ndarray | None = None,
    with_scaling: bool = True,
    crop_box: tuple[Any, Any] | None = None,
    voxel_size: float | None = None,
    backend: Backend = "auto",
) -> FScore:
    """The full T&T F-score of appendix D for a point set (e.g. Gaussian centres: the "official" F-score).

    Args:
        pred: ``(N, 3)`` predicted points.
        gt: ``(M, 3)`` reference points.
        tau: threshold in world units (paper: Barn 1 cm, Caterpillar 5 mm, Ignatius 3 mm, Truck 5 mm).
        icp: refine the alignment with :func:`refine_alignment` (needs open3d); ``False`` evaluates as given.
        init: initial alignment ``(4, 4)`` (identity by default).
        with_scaling: passed to :func:`refine_alignment`.
        crop_box: optional ``(box_min, box_max)``; both clouds are cropped after alignment.
        voxel_size: down-sampling voxel (``None`` = ``tau / 2``).
        backend: nearest-neighbour backend.

    Returns:
        :class:`FScore` with the transform used.

    Raises:
        MissingDependencyError: ``icp=True`` without open3d (pass ``icp=False`` to evaluate without it).
    """
    p = _check_points("pred", pred)
    g = _check_points("gt", gt, allow_empty=False)
    T = np.eye(4) if init is None else np.asarray(init, dtype=np.float64)
    if icp and p.shape[0] > 0:
        T = refine_alignment(p, g, tau, init=T, with_scaling=with_scaling)
    p = transform_points(p, T)
    if crop_box is not None:
        p, g = crop_to_box(p, *crop_box), crop_to_box(g, *crop_box)
        if g.shape[0] == 0:
            raise ConfigError(f"crop_box {crop_box} leaves no reference point; check its corners and units")
    r = precision_recall_fscore(p, g, tau, voxel_size=voxel_size, backend=backend)
    return FScore(r.precision, r.recall, r.fscore, r.tau, r.num_pred, r.num_gt, transform=T)
