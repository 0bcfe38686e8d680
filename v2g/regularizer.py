"""``V2GRegularizer``: the one stateful object of the core.

It stores restored clips as compact teacher records, draws frame pairs (inside one clip, stride 1 or 2), computes the
reliability-weighted V2G loss from rendered depths, and applies the warm-up and the cap. It never calls
``backward()`` or an optimizer.

Inside a GPU trainer:
    - *precision*: the geometry and the loss run in float32 with autocast disabled, whatever the host's autocast state
      and depth dtype; a bf16 / fp16 depth gets its gradient in its own dtype;
    - *syncs*: the warm-up, the cap and every counter live on the device; a step reads back one small vector (its
      ``info``), and none with ``sync=False`` until the host reads ``out.info``;
    - *DDP*: each rank owns a disjoint shard of every clip's pairs (teacher computed once across ranks) and draws with
      a seed of (seed, rank, draw), so there is no collective anywhere and resume is reproducible per rank;
    - *memory*: the teacher cache is held to a RAM budget (default 1 GiB) and spills to memory-mapped files.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import pluggy
import torch

from v2g._checks import split_depth_result
from v2g._fused import fused_v2g_terms
from v2g.cache import DEFAULT_CACHE_BUDGET, TeacherCache, TeacherRecord, release_freed_memory, weight_table
from v2g.cameras import Cameras
from v2g.config import V2GConfig
from v2g.errors import ConfigError, ShapeError
from v2g.flow import (
    _pair_projection,
    compute_dtype,
    full_precision,
    geometry_induced_flow,
    homogeneous_grid,
    pixel_grid,
)
from v2g.frames import check_restored_frames
from v2g.hookspecs import hookimpl
from v2g.masks import teacher_reliability
from v2g.pairs import distributed_rank, drawable_pairs, epipole_extent, shard_owner, step_seed
from v2g.parallax import far_mask
from v2g.reliability import TRUST_INFO_KEYS, geometry_landing, trust_gates
from v2g.resolution import resample_flow, resize_frames
from v2g.schedule import scheduled_term
from v2g.teacher import DISTeacher, FlowTeacher

__all__ = ["RenderDepthFn", "V2GOutput", "V2GPair", "V2GRegularizer"]

RenderDepthFn = Callable[[Cameras, bool], Any]
"""``fn(cameras, requires_grad) -> depth (B,1,H,W)`` or ``(depth, alpha)``: camera z-depth (and alpha) at the clip's
resolution; with ``requires_grad=False`` it may run under ``torch.no_grad``."""

DepthArg = torch.Tensor | Sequence[torch.Tensor]

_STATE_VERSION = 2
_TEACHER_CHUNK = 8  # pairs per teacher / reliability call: bounds memory at 480 x 720
DEFAULT_CHECKPOINT_CACHE = 64 << 20
"""``state_dict()`` includes the teacher cache by default only up to this size (64 MiB)."""


@dataclass
class V2GPair:
    """One drawn directed pair: flow from frame ``src`` to frame ``dst`` of clip ``clip_id``."""

    clip_id: str
    src: int
    dst: int
    cameras_src: Cameras
    cameras_dst: Cameras

    @property
    def stride(self) -> int:
        return abs(self.dst - self.src)


class V2GOutput:
    """Result of one V2G update.

    Attributes:
        loss: scalar tensor to add to the host's loss: ``cap_scale * weight * raw_loss`` (a differentiable zero when
            the update was skipped).
        info: record for logging: ``skipped`` (None or the reason), ``pair`` (clip_id, src, dst; ``pairs`` lists all
            of a multi-pair step), ``num_pairs``, ``raw_loss``, ``weight`` (lambda after warm-up), ``cap_scale``,
            ``capped``, ``term``, ``base_loss``, ``share`` (term / base loss), ``valid_fraction``, ``valid_updates``,
            ``nonfinite_depth``, ``nonfinite_teacher``, ``cap_bind_rate`` and ``mean_share`` (over all valid updates
            so far) and the trust gates' record (:data:`v2g.reliability.TRUST_INFO_KEYS`, ``effective_weight``;
            None for a gate that is off). Built on first access when the step ran with ``sync=False``: reading it is
            the step's one device-to-host sync.
    """

    def __init__(
        self,
        loss: torch.Tensor,
        info: dict[str, Any] | None = None,
        *,
        pending: Callable[[], dict[str, Any]] | None = None,
    ) -> None:
        self.loss = loss
        self._info = info if pending is None else None
        self._pending = pending

    @property
    def info(self) -> dict[str, Any]:
        if self._info is None and self._pending is not None:
            self._info, self._pending = self._pending(), None
        return self._info if self._info is not None else {}

    def __repr__(self) -> str:
        return (
            f"V2GOutput(loss={self.loss!r}, info={'<not read yet>' if self._info is None else self._info!r})"
        )


@dataclass
class _Clip:
    cameras: Cameras  # on the CPU, float64
    given: Cameras  # as the host gave them (device, dtype): drawn pairs come back in these
    records: dict[tuple[int, int], TeacherRecord]
    rows: dict[tuple[int, int], int]  # directed pair -> row of projection / offset
    projection: torch.Tensor  # (P, 3, 3) float64 M = K_dst R K_src^-1 per directed pair
    offset: torch.Tensor  # (P, 3) float64 b = K_dst t
    nonfinite_teacher: int
    zero_baseline_pairs: int
    rotation_only_pairs: int
    on_device: dict[tuple[str, torch.dtype], tuple[torch.Tensor, torch.Tensor]]
    frames: torch.Tensor | None = (
        None  # (T, 3, H, W) uint8 restored frames on the render grid (arbitration only)
    )
    far: torch.Tensor | None = (
        None  # (T, 1, H, W) bool: the teacher puts the pixel at infinity (infinity rule)
    )
    teacher_width: int | None = None  # width of the frames the teacher saw (the tolerance is in their pixels)
    axial_pairs: int = 0  # pairs left out by the forward-motion rule
    far_on_device: dict[str, torch.Tensor] = field(default_factory=dict)

    def far_at(self, index: int, device: torch.device) -> torch.Tensor | None:
        """(1, 1, H, W) bool infinity mask of source frame ``index`` on ``device`` (copied there once)."""
        if self.far is None:
            return None
        key = str(device)
        if key not in self.far_on_device:
            self.far_on_device[key] = self.far.to(device)
        return self.far_on_device[key][index : index + 1]

    def geometry(self, device: torch.device, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
        """M and b of every pair on ``device`` in ``dtype``, copied there once (asynchronously from pinned memory)."""
        key = (str(device), dtype)
        if key not in self.on_device:
            m, b = self.projection.to(dtype), self.offset.to(dtype)
            if device.type == "cuda":
                m, b = m.pin_memory(), b.pin_memory()
            self.on_device[key] = (m.to(device, non_blocking=True), b.to(device, non_blocking=True))
        return self.on_device[key]


def _resolve_device(name: str, map_location: torch.device | str | None) -> torch.device:
    """The device a checkpoint's clip is used on: ``map_location``, else the saved one if this machine has it."""
    if map_location is not None:
        return torch.device(map_location)
    device = torch.device(name)
    if device.type == "cuda" and (
        not torch.cuda.is_available() or (device.index or 0) >= torch.cuda.device_count()
    ):
        return torch.device("cpu")
    if device.type == "mps" and not (hasattr(torch.backends, "mps") and torch.backends.mps.is_available()):
        return torch.device("cpu")
    return device


def _pooled_reliability(records: list[dict[str, torch.Tensor]], like: torch.Tensor) -> torch.Tensor:
    """R over all pairs of an update: surviving confident mass / confident mass (1 when there is none)."""
    kept = cast(torch.Tensor, sum(r["kept_mass"] for r in records))
    base = cast(torch.Tensor, sum(r["base_mass"] for r in records))
    return torch.where(base > 0, kept / base.clamp_min(1e-12), torch.ones_like(base)).to(like.device)


def _trust_stats(
    records: list[dict[str, torch.Tensor]], reliability: torch.Tensor, dtype: torch.dtype
) -> torch.Tensor:
    """(len(TRUST_INFO_KEYS),) the gates' record averaged over the pairs (NaN where undefined), on the device."""
    rows = [reliability.to(dtype).reshape(())]
    for key in TRUST_INFO_KEYS[1:]:
        if records:
            rows.append(torch.stack([r[key].to(dtype).reshape(()) for r in records]).nanmean())
        else:  # no gate on: nothing was measured
            rows.append(torch.full((), float("nan"), dtype=dtype, device=reliability.device))
    return torch.stack(rows)


def _infinity_mask(
    records: dict[tuple[int, int], TeacherRecord],
    keys: list[tuple[int, int]],
    projection: torch.Tensor,
    offset: torch.Tensor,
    frames: int,
    size: tuple[int, int],
    tolerance: float,
    gamma: float,
    radius: int,
) -> torch.Tensor:
    """(T, 1, H, W) bool: :func:`v2g.parallax.far_mask` of every source frame from the cached records of its pairs
    (weighted by ``C^gamma``; ``tolerance`` and ``radius`` in render pixels)."""
    height, width = size
    homog = homogeneous_grid(height, width, dtype=torch.float32)
    grid = homog[:, :2].view(1, 2, height, width)
    lut = weight_table(gamma, dtype=torch.float32)
    projection, offset = projection.float(), offset.float()
    by_source: dict[int, list[int]] = {}
    for row, (i, _) in enumerate(keys):
        by_source.setdefault(i, []).append(row)
    far = torch.zeros(frames, 1, height, width, dtype=torch.bool)
    for i, rows in by_source.items():  # one source frame at a time bounds memory
        recs = [records[keys[r]] for r in rows]
        landing = torch.stack([r.flow.float() for r in recs]) + grid
        weight = torch.stack([lut[r.code.long()] for r in recs])
        rays = (projection[rows] @ homog).view(len(rows), 3, height, width)
        b = offset[rows].view(len(rows), 3, 1, 1)
        far[i] = far_mask(landing, rays, b, weight, tolerance=tolerance, radius=radius)[0]
    return far


def _restorer_cameras(frames: Any, cameras: Cameras) -> Cameras:
    """The cameras at the frames' size when the frames are larger than the render grid (the restorer's
    resolution), else the cameras as given (so that the frame check reports a real mismatch)."""
    if isinstance(frames, torch.Tensor) and frames.ndim == 4 and isinstance(cameras, Cameras):
        fine_h, fine_w = frames.shape[-2:]
        if (
            fine_h >= cameras.height
            and fine_w >= cameras.width
            and (fine_h, fine_w) != (cameras.height, cameras.width)
        ):
            return cameras.resize(int(fine_h), int(fine_w))
    return cameras


def _tally_dtype(device: torch.device) -> torch.dtype:
    return torch.float32 if device.type == "mps" else torch.float64  # MPS has no float64


class V2GRegularizer:
    """Adds V2G flow distillation to any trainer.

    Args:
        config: numbers of the method (defaults: the paper's).
        teacher: flow estimator (default :class:`v2g.DISTeacher`, works offline).
        plugin_manager: optional pluggy manager whose first-result hooks may replace the teacher, the pair
            selection or the depth source, and whose ``v2g_after_step`` receives every info record. The regularizer
            is itself a plugin: ``pm.register(reg)`` makes it answer the host's lifecycle hooks.
        cache_budget_bytes: RAM budget of the teacher cache (default 1 GiB; a 49-frame 480 x 720 clip needs 328 MB).
            Clips past it are memory-mapped from ``spill_dir``. ``None``: no budget.
        spill_dir: folder for the memory-mapped teacher files (default: a private temporary folder, created on the
            first spill with one warning).
        rank, world_size: this process's place in a data-parallel group (default: from ``torch.distributed`` when it
            is initialised, else 0 and 1).
        shard_pairs: under ``world_size > 1``, each rank owns a disjoint shard of every clip's pairs: it computes only
            their teacher flows and draws only among them (default True; pass False when each rank adds its own,
            different clips).
        checkpoint_cache_bytes: :meth:`state_dict` includes the teacher cache by default only while it is at most
            this large (default 64 MiB); larger caches are re-added by the host on resume.

    Example:
        >>> reg = V2GRegularizer()
        >>> reg.add_clip(frames, cameras, clip_id="round0/clip0")   # (T,3,H,W) in [0,1], T cameras at H x W
        >>> out = reg.step(render_depth=lambda cams, grad: render(cams), base_loss=loss)
        >>> (loss + out.loss).backward()
    """

    def __init__(
        self,
        config: V2GConfig | None = None,
        *,
        teacher: FlowTeacher | None = None,
        plugin_manager: pluggy.PluginManager | None = None,
        cache_budget_bytes: int | None = DEFAULT_CACHE_BUDGET,
        spill_dir: str | os.PathLike[str] | None = None,
        rank: int | None = None,
        world_size: int | None = None,
        shard_pairs: bool = True,
        checkpoint_cache_bytes: int = DEFAULT_CHECKPOINT_CACHE,
    ) -> None:
        if config is not None and not isinstance(config, V2GConfig):
            raise ConfigError(
                f"V2GRegularizer: expected config to be a V2GConfig, got {type(config).__name__}."
            )
        self.config = config or V2GConfig()
        self.teacher: FlowTeacher = teacher if teacher is not None else DISTeacher()
        self.plugin_manager = plugin_manager
        found_rank, found_world = distributed_rank()
        self.rank = found_rank if rank is None else int(rank)
        self.world_size = found_world if world_size is None else int(world_size)
        if not 0 <= self.rank < self.world_size:
            raise ConfigError(
                f"V2GRegularizer: expected 0 <= rank < world_size, got rank={self.rank}, "
                f"world_size={self.world_size}.",
                expected="0 <= rank < world_size",
                actual=(self.rank, self.world_size),
            )
        self.shard_pairs = bool(shard_pairs) and self.world_size > 1
        self.checkpoint_cache_bytes = int(checkpoint_cache_bytes)
        self._cache = TeacherCache(cache_budget_bytes, spill_dir)
        self._clips: dict[str, _Clip] = {}
        self._candidates: list[tuple[str, int, int]] = []
        self._by_source: dict[tuple[str, int], list[int]] | None = None
        self._pending: dict[str, list[tuple[int, int]] | None] = {}  # clip -> expected pairs (None: any)
        self._clip_order: list[str] = []
        self._generator = torch.Generator().manual_seed(self.config.seed)
        self._draws = 0
        self.steps = 0
        self._tally = torch.zeros(3, dtype=torch.float64)  # valid updates, cap binds, sum of shares
        self._grid_cache: dict[tuple[Any, ...], tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = {}
        self._warned: set[str] = set()

    # -- counters ------------------------------------------------------------------------------------------------
    @property
    def valid_updates(self) -> int:
        """Valid updates so far (reads the device counter: a sync on an accelerator)."""
        return int(self._tally[0].item())

    def _warn_once(self, key: str, message: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            warnings.warn(message, RuntimeWarning, stacklevel=4)

    def _far_mask(
        self,
        records: dict[tuple[int, int], TeacherRecord],
        keys: list[tuple[int, int]],
        projection: torch.Tensor,
        offset: torch.Tensor,
        cams: Cameras,
        teacher_width: int,
    ) -> torch.Tensor | None:
        """The infinity rule's (T, 1, H, W) mask of a clip, or None when the rule is off."""
        cfg = self.config
        if cfg.infinity_parallax_px is None:
            return None
        # the tolerance is the teacher's resolution, in pixels of the frames it saw: on the render grid
        tolerance = cfg.infinity_parallax_px * cams.width / teacher_width
        return _infinity_mask(
            records,
            keys,
            projection,
            offset,
            len(cams),
            (cams.height, cams.width),
            tolerance,
            cfg.gamma,
            cfg.infinity_radius,
        )

    # -- clips ---------------------------------------------------------------------------------------------------
    def clear(self) -> None:
        """Drops every stored clip (the host replaced its pseudo-views). Counters and the RNG continue."""
        self._clips.clear()
        self._cache.clear()
        self._candidates.clear()
        self._pending.clear()
        self._clip_order = []
        self._by_source = None

    @property
    def clip_ids(self) -> list[str]:
        return list(self._clips)

    @property
    def pending_clips(self) -> list[str]:
        """Clips a loaded checkpoint listed without their teacher cache: re-add them with :meth:`add_clip`."""
        return list(self._pending)

    @property
    def num_pairs(self) -> int:
        """Number of drawable directed pairs (on this rank)."""
        return len(self._candidates)

    def cache_nbytes(self) -> int:
        """Bytes held by the teacher cache (RAM and memory-mapped files)."""
        frames = sum(c.frames.numel() for c in self._clips.values() if c.frames is not None)
        return frames + self._cache.ram_nbytes() + self._cache.spilled_nbytes()

    def cache_memory(self) -> dict[str, Any]:
        """``ram_bytes``, ``spilled_bytes`` and ``budget_bytes`` of the teacher cache."""
        return {
            "ram_bytes": self._cache.ram_nbytes(),
            "spilled_bytes": self._cache.spilled_nbytes(),
            "budget_bytes": self._cache.budget_bytes,
        }

    def _teacher(
        self, frames: torch.Tensor, index_a: list[int], index_b: list[int], clip_id: str, cameras: Cameras
    ) -> torch.Tensor:
        """Flows frames[index_a[k]] -> frames[index_b[k]]: a plugin's, else the teacher's (``pairwise`` if it has
        one, so that per-frame preprocessing is shared by the pairs)."""
        flow = None
        if self.plugin_manager is not None:
            ia = torch.tensor(index_a, device=frames.device)
            ib = torch.tensor(index_b, device=frames.device)
            flow = self.plugin_manager.hook.v2g_teacher_flow(
                images_a=frames[ia],
                images_b=frames[ib],
                clip_id=clip_id,
                index_a=list(index_a),
                index_b=list(index_b),
                cameras_a=cameras[list(index_a)],
                cameras_b=cameras[list(index_b)],
            )
        if flow is None:
            pairwise = getattr(self.teacher, "pairwise", None)
            if callable(pairwise):
                flow = pairwise(frames, index_a, index_b)
            else:
                ia = torch.tensor(index_a, device=frames.device)
                ib = torch.tensor(index_b, device=frames.device)
                flow = self.teacher(frames[ia], frames[ib])
        expected = (len(index_a), 2, frames.shape[-2], frames.shape[-1])
        if not isinstance(flow, torch.Tensor) or tuple(flow.shape) != expected:
            got = tuple(flow.shape) if isinstance(flow, torch.Tensor) else type(flow).__name__
            raise ShapeError(
                f"V2GRegularizer.add_clip: the teacher returned {got} for {len(index_a)} pairs, expected "
                f"flow of shape {expected} in pixels.",
                expected=expected,
                actual=got,
            )
        return flow

    def add_clip(self, frames: torch.Tensor, cameras: Cameras, clip_id: str | None = None) -> str:
        """Stores one restored clip: computes its teacher flows (all pairs this rank owns, both directions) and caches
        them on the CPU (in RAM within the budget, else memory-mapped).

        Args:
            frames: (T, 3, H, W) restored frames, float in [0, 1], T >= 2, in trajectory order (any device; they are
                not kept). Checked by :func:`v2g.frames.check_restored_frames`.
            cameras: T cameras at H x W.
            clip_id: identifier; default ``"clip<k>"``. Adding an existing id replaces that clip; re-adding a clip a
                checkpoint listed (:attr:`pending_clips`) restores it in place.

        Returns:
            The clip id.

        Raises:
            ShapeError, InputError: frames that are not a float (T >= 2, 3, H, W) clip in [0, 1] matching the cameras,
                or that are non-finite or constant (the message names the frame and the fix).
        """
        fn = "V2GRegularizer.add_clip"
        if not isinstance(cameras, Cameras):
            raise ConfigError(f"{fn}: expected cameras to be v2g.Cameras, got {type(cameras).__name__}.")
        # the teacher at the restorer's resolution: frames may be larger than the cameras' (render) grid
        fine_cameras = _restorer_cameras(frames, cameras)
        frames = check_restored_frames(frames, source=fn, cameras=fine_cameras, min_frames=2)
        height, width = cameras.height, cameras.width
        clip_id = clip_id if clip_id is not None else f"clip{len(self._clips)}"
        cams = cameras.to(device="cpu", dtype=torch.float64)
        cfg = self.config
        pairs, zero_baseline, rotation_only = drawable_pairs(cams, cfg.strides, cfg.min_baseline)
        axial = 0
        if cfg.axial_extent is not None and pairs:
            outside = epipole_extent(cams, [i for i, _ in pairs], [j for _, j in pairs]) > cfg.axial_extent
            axial = int((~outside).sum())
            pairs = [p for p, keep in zip(pairs, outside.tolist()) if keep]
            if not pairs:
                self._warn_once(
                    "axial",
                    f"{fn}: every pair of clip {clip_id!r} is axial (the camera moves along its viewing direction, "
                    f"the focus of expansion inside the frame), so V2G draws none of them (axial_extent="
                    f"{cfg.axial_extent}, docs/core.md); V2GConfig(axial_extent=None), the default, draws them.",
                )
        if self.shard_pairs:
            pairs = [p for k, p in enumerate(pairs) if shard_owner(clip_id, k, self.world_size) == self.rank]
        directed = len(pairs) * (2 if cfg.bidirectional else 1)
        pin = torch.cuda.is_available() and "cuda" in (cameras.device.type, frames.device.type)
        store = self._cache.open_clip(clip_id, directed, height, width, pin=pin)
        nonfinite = 0
        frames = frames.detach().float()
        rel_kwargs = cfg.reliability_kwargs(width)
        for start in range(0, len(pairs), _TEACHER_CHUNK):
            nonfinite += self._store_chunk(
                store,
                frames,
                pairs[start : start + _TEACHER_CHUNK],
                clip_id,
                fine_cameras,
                (height, width),
                rel_kwargs,
            )
        keys = list(store.records)
        rows = {key: r for r, key in enumerate(keys)}
        if keys:
            projection, offset = _pair_projection(cams[[i for i, _ in keys]], cams[[j for _, j in keys]])
        else:
            projection, offset = (
                torch.zeros(0, 3, 3, dtype=torch.float64),
                torch.zeros(0, 3, dtype=torch.float64),
            )
        teacher_width = int(frames.shape[-1])
        far = self._far_mask(store.records, keys, projection, offset, cams, teacher_width)
        given = cams.to(device=cameras.device, dtype=cameras.dtype)
        kept = None
        if cfg.arbitration_margin is not None:  # the arbitration reads the restored frames at step time
            kept = (resize_frames(frames, height, width).clamp(0, 1) * 255).round().to(torch.uint8).cpu()
        del frames
        release_freed_memory()  # the teacher's transients would otherwise stay resident (glibc keeps freed pages)
        self._clips.pop(clip_id, None)  # a replaced clip moves to the end, as its pairs do
        self._clips[clip_id] = _Clip(
            cams,
            given,
            store.records,
            rows,
            projection,
            offset,
            nonfinite,
            zero_baseline,
            rotation_only,
            {},
            kept,
            far,
            teacher_width,
            axial,
        )
        self._candidates = [c for c in self._candidates if c[0] != clip_id]
        self._candidates.extend((clip_id, i, j) for (i, j) in keys)
        if clip_id in self._pending:
            expected = self._pending.pop(clip_id)
            if expected is not None and expected != keys:
                self._warn_once(
                    f"changed:{clip_id}",
                    f"{fn}: clip {clip_id!r} was re-added with other pairs than "
                    "the checkpoint listed; its draws after resume differ from the uninterrupted run.",
                )
            if not self._pending:
                self._apply_order(self._clip_order)
        self._by_source = None
        return clip_id

    def _apply_order(self, order: list[str]) -> None:
        """Orders the clips (and so the drawable pairs, which follow them) as ``order``, the rest after."""
        ranked = {cid: k for k, cid in enumerate(order)}
        self._clips = dict(sorted(self._clips.items(), key=lambda item: ranked.get(item[0], len(ranked))))
        self._candidates = [(cid, i, j) for cid, clip in self._clips.items() for (i, j) in clip.records]
        self._by_source = None

    def _store_chunk(
        self,
        store: Any,
        frames: torch.Tensor,
        chunk: list[tuple[int, int]],
        clip_id: str,
        cameras: Cameras,
        size: tuple[int, int],
        rel_kwargs: dict[str, Any],
    ) -> int:
        """Teacher flows of one chunk of pairs, both directions (at the frames' resolution, resampled to ``size``),
        packed into ``store``; returns the non-finite count."""
        firsts, seconds = [p[0] for p in chunk], [p[1] for p in chunk]
        flows = (
            self._teacher(frames, firsts + seconds, seconds + firsts, clip_id, cameras).detach().float().cpu()
        )
        flows = resample_flow(flows, *size)
        nonfinite = int((~torch.isfinite(flows)).sum())
        fw, bw = flows[: len(chunk)], flows[len(chunk) :]
        valid_f, conf_f = teacher_reliability(fw, bw, **rel_kwargs)
        valid_b, conf_b = (
            teacher_reliability(bw, fw, **rel_kwargs) if self.config.bidirectional else (None, None)
        )
        for k, (i, j) in enumerate(chunk):
            store.put((i, j), TeacherRecord.pack(fw[k], valid_f[k], conf_f[k]))
            if self.config.bidirectional:
                store.put(
                    (j, i),
                    TeacherRecord.pack(bw[k], cast(torch.Tensor, valid_b)[k], cast(torch.Tensor, conf_b)[k]),
                )
        return nonfinite

    def clip_stats(self, clip_id: str) -> dict[str, Any]:
        """Per-clip facts: directed pairs (on this rank), mean teacher coverage, the fraction of the frames' pixels the
        infinity rule puts at infinity (None when it is off), non-finite teacher values, pairs left out for zero
        baseline, pure rotation or axial motion (``V2GConfig.axial_extent``), and whether the clip is memory-mapped."""
        clip = self._clips[clip_id]
        coverage = [float((r.code > 0).float().mean()) for r in clip.records.values()]
        return {
            "pairs": len(clip.records),
            "teacher_coverage": sum(coverage) / max(len(coverage), 1),
            "far_fraction": float(clip.far.double().mean()) if clip.far is not None else None,
            "nonfinite_teacher": clip.nonfinite_teacher,
            "zero_baseline_pairs": clip.zero_baseline_pairs,
            "rotation_only_pairs": clip.rotation_only_pairs,
            "axial_pairs": clip.axial_pairs,
            "spilled": self._cache.is_spilled(clip_id),
        }

    # -- pairs ---------------------------------------------------------------------------------------------------
    def _draw_generator(self) -> torch.Generator:
        """The sampler: one stateful generator in one process; under DDP one seeded per (seed, rank, draw), so that
        any rank's checkpoint resumes every rank exactly."""
        if self.world_size > 1:
            self._generator.manual_seed(step_seed(self.config.seed, self.rank, self._draws))
        self._draws += 1
        return self._generator

    def _steered(self, source: tuple[str, int], generator: torch.Generator) -> tuple[str, int, int] | None:
        if self._by_source is None:
            self._by_source = {}
            for k, (cid, i, _) in enumerate(self._candidates):
                self._by_source.setdefault((cid, i), []).append(k)
        matches = self._by_source.get((str(source[0]), int(source[1])))
        if not matches:
            return None  # e.g. only zero-baseline partners or another rank's shard: the uniform draw decides
        return self._candidates[matches[int(torch.randint(len(matches), (1,), generator=generator))]]

    def sample_pairs(self, count: int = 1, *, source: tuple[str, int] | None = None) -> list[V2GPair]:
        """Draws ``count`` directed pairs (uniform over the stored pairs, or by the ``v2g_select_pair`` hook).

        Args:
            count: pairs to draw (with replacement).
            source: ``(clip_id, t)``: the first pair starts at frame t of that clip (uniform among such pairs), e.g.
                the pseudo-view the host renders this step anyway; when there is none, the usual draw decides.
                This explicit argument takes precedence over a ``v2g_select_pair`` plugin.

        Returns:
            The pairs; empty when no clip is stored. Each call advances the sampler.
        """
        if self._pending:
            raise ConfigError(
                f"V2GRegularizer: the loaded checkpoint listed clips {sorted(self._pending)} without "
                "their teacher cache; re-add them with reg.add_clip(frames, cameras, clip_id=...) after "
                "load_state_dict (see reg.pending_clips), or call reg.clear() to drop them."
            )
        if count < 1:
            raise ConfigError(f"V2GRegularizer.sample_pairs: expected count >= 1, got {count}.")
        if not self._candidates:
            return []
        generator = self._draw_generator()
        pairs = []
        for k in range(count):
            choice = self._steered(source, generator) if (k == 0 and source is not None) else None
            if choice is None and self.plugin_manager is not None:
                choice = self.plugin_manager.hook.v2g_select_pair(
                    candidates=list(self._candidates), generator=generator, step=self.steps
                )
            if choice is None:
                choice = self._candidates[
                    int(torch.randint(len(self._candidates), (1,), generator=generator))
                ]
            clip_id, i, j = choice
            if clip_id not in self._clips or (i, j) not in self._clips[clip_id].records:
                raise ConfigError(
                    f"V2GRegularizer.sample_pair: the selected pair {choice!r} is not a stored pair."
                )
            given = self._clips[clip_id].given
            pairs.append(V2GPair(clip_id, i, j, given[i], given[j]))
        return pairs

    def sample_pair(self, source: tuple[str, int] | None = None) -> V2GPair | None:
        """Draws this step's directed pair (see :meth:`sample_pairs`); None when no clip is stored.

        ``source=(clip_id, t)`` asks for a pair starting at frame t of that clip (the explicit replacement of a
        ``v2g_select_pair`` plugin with a flag). Each call advances the sampler, so call it once per step.
        """
        pairs = self.sample_pairs(1, source=source)
        return pairs[0] if pairs else None

    # -- losses --------------------------------------------------------------------------------------------------
    def _grids(
        self, height: int, width: int, device: torch.device, dtype: torch.dtype
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Pixel grid, homogeneous grid and confidence-weight table, cached per size, device and dtype."""
        key = (height, width, str(device), dtype)
        if key not in self._grid_cache:
            self._grid_cache[key] = (
                pixel_grid(height, width, device=device, dtype=dtype),
                homogeneous_grid(height, width, device=device, dtype=dtype),
                weight_table(self.config.gamma, device=device, dtype=dtype),
            )
        return self._grid_cache[key]

    def _finish(self, out: V2GOutput, sync: bool) -> V2GOutput:
        self.steps += 1
        hook = self.plugin_manager.hook.v2g_after_step if self.plugin_manager is not None else None
        if sync or (hook is not None and hook.get_hookimpls()):
            info = out.info  # the step's one device-to-host read
            if hook is not None:
                hook(info=info)
        return out

    def _skip(self, reason: str, *, sync: bool = True, **extra: Any) -> V2GOutput:
        tally = self._tally

        def build() -> dict[str, Any]:
            valid_updates, binds, shares = tally.tolist()
            return {
                "skipped": reason,
                "raw_loss": 0.0,
                "weight": 0.0,
                "cap_scale": 1.0,
                "capped": False,
                "term": 0.0,
                "share": 0.0,
                "valid_fraction": 0.0,
                "num_pairs": 0,
                "valid_updates": int(valid_updates),
                "cap_bind_rate": binds / valid_updates if valid_updates else 0.0,
                "mean_share": shares / valid_updates if valid_updates else 0.0,
                **extra,
            }

        return self._finish(V2GOutput(torch.zeros((), device=tally.device), pending=build), sync)

    def loss_from_depths(
        self,
        pair: V2GPair | Sequence[V2GPair],
        depth_src: DepthArg,
        depth_dst: DepthArg | None = None,
        *,
        alpha_src: DepthArg | None = None,
        base_loss: torch.Tensor | float | None = None,
        sync: bool = True,
    ) -> V2GOutput:
        """The V2G update for drawn pairs from depths the host already rendered (the lower layer of :meth:`step`).

        Several pairs make one update: their losses are pooled (``sum W rho / sum W`` over all pairs, as
        :func:`v2g.v2g_loss` pools a batch), with one cap and one warm-up tick.

        Args:
            pair: from :meth:`sample_pair`, or a list from :meth:`sample_pairs`.
            depth_src: (K, 1, H, W) differentiable camera z-depth of the pairs' source cameras at the clip's
                resolution, or a list of K (1, 1, H_k, W_k) (pairs of clips of different sizes). Any float dtype
                (bf16 / fp16 too); the loss is computed in float32.
            depth_dst: the same for the target cameras (detached; masks occlusions), optional.
            alpha_src: the same shape as ``depth_src``: rendered alpha of the source views; pixels below
                ``config.min_alpha`` are masked.
            base_loss: the host's base reconstruction loss this step, for the cap (None: no cap). A non-finite or
                non-positive base loss skips the update (it admits no V2G term).
            sync: build ``info`` now (one device-to-host read); False defers it to the first access of
                ``out.info``, so that a step reads nothing back.

        Returns:
            :class:`V2GOutput`; NaN/inf depths are masked out and counted in ``info["nonfinite_depth"]``.
        """
        fn = "V2GRegularizer.loss_from_depths"
        pairs = [pair] if isinstance(pair, V2GPair) else list(pair)
        if not pairs:
            raise ConfigError(f"{fn}: expected at least one pair.")
        srcs = self._per_pair(fn, "depth_src", depth_src, pairs)
        dsts = (
            self._per_pair(fn, "depth_dst", depth_dst, pairs)
            if depth_dst is not None
            else [None] * len(pairs)
        )
        alphas = (
            self._per_pair(fn, "alpha_src", alpha_src, pairs)
            if alpha_src is not None
            else [None] * len(pairs)
        )
        device = srcs[0].device
        work = compute_dtype(srcs[0].dtype)
        counted = torch.is_grad_enabled() and all(d.requires_grad for d in srcs)
        if not counted:
            self._warn_once(
                "no-grad",
                f"{fn}: depth_src does not require grad, so the V2G term cannot change the "
                "model; such updates are reported but not counted (the warm-up does not advance). "
                "Render the source view with gradients (render_depth(cameras, True)).",
            )
        base = None
        if base_loss is not None:
            base = (
                base_loss.detach().to(device=device, dtype=_tally_dtype(device)).reshape(())
                if isinstance(base_loss, torch.Tensor)
                else torch.full((), float(base_loss), device=device, dtype=_tally_dtype(device))
            )
        if self._tally.device != device:
            self._tally = self._tally.to(device=device, dtype=_tally_dtype(device))
        with full_precision(device):
            (numerator, total, count, nonfinite), trust = self._pooled_terms(
                pairs,
                cast(list[torch.Tensor], srcs),
                cast("list[torch.Tensor | None]", dsts),
                cast("list[torch.Tensor | None]", alphas),
                work,
            )
            raw = numerator / total.clamp_min(self.config.eps)
            reliability = (
                _pooled_reliability(trust, raw) if self.config.reliability_weight else torch.ones_like(raw)
            )
            raw = raw * reliability.to(
                raw.dtype
            )  # the trust-scaled term: capped and warmed up as the paper's
            valid = (count > 0) & torch.isfinite(raw)
            if not counted:
                valid = torch.zeros_like(valid)
            if base is not None:
                valid = valid & torch.isfinite(base) & (base > 0)
            cfg = self.config
            loss, weight, factor, self._tally = scheduled_term(
                raw,
                valid,
                self._tally,
                base,
                lambda_v2g=cfg.lambda_v2g,
                warmup_updates=cfg.warmup_updates,
                cap_ratio=cfg.cap_ratio,
            )
            dt = self._tally.dtype
            stats = torch.cat(
                [
                    torch.stack(
                        [
                            raw.detach().to(dt),
                            count.to(dt),
                            nonfinite.to(dt),
                            weight,
                            factor,
                            valid.to(dt),
                            base if base is not None else torch.zeros_like(weight),
                        ]
                    ),
                    self._tally,
                    _trust_stats(trust, reliability, dt),
                ]
            )
        pixels = sum(d.shape[0] * d.shape[-2] * d.shape[-1] for d in srcs)
        source_views = [d.detach() for d in srcs]

        def build() -> dict[str, Any]:
            return self._info(pairs, stats, pixels, counted, base is not None, source_views)

        return self._finish(V2GOutput(loss, None, pending=build), sync)

    def _per_pair(self, fn: str, name: str, value: DepthArg, pairs: list[V2GPair]) -> list[torch.Tensor]:
        """Splits a (K, 1, H, W) tensor or a list of K maps into K (1, 1, H_k, W_k) maps and checks each."""
        if isinstance(value, torch.Tensor):
            if value.ndim != 4 or value.shape[0] != len(pairs) or value.shape[1] != 1:
                height, width = pairs[0].cameras_src.height, pairs[0].cameras_src.width
                raise ShapeError(
                    f"{fn}: expected {name} of shape ({len(pairs)}, 1, {height}, {width}) (one map per "
                    f"pair at the clip's resolution), got {tuple(value.shape)}.",
                    expected=(len(pairs), 1, height, width),
                    actual=tuple(value.shape),
                )
            maps = [value] if len(pairs) == 1 else list(value.split(1))
        else:
            maps = list(value)
            if len(maps) != len(pairs):
                raise ShapeError(
                    f"{fn}: expected {len(pairs)} {name} maps (one per pair), got {len(maps)}.",
                    expected=len(pairs),
                    actual=len(maps),
                )
        for k, (m, p) in enumerate(zip(maps, pairs)):
            height, width = self._clips[p.clip_id].given.height, self._clips[p.clip_id].given.width
            if not isinstance(m, torch.Tensor) or tuple(m.shape) != (1, 1, height, width):
                got = tuple(m.shape) if isinstance(m, torch.Tensor) else type(m).__name__
                raise ShapeError(
                    f"{fn}: expected {name} of shape (1, 1, {height}, {width}) (the clip's frames) for "
                    f"pair {k}, got {got}; render at pair.cameras_src's resolution, one channel.",
                    expected=(1, 1, height, width),
                    actual=got,
                )
            if not m.is_floating_point():
                raise ShapeError(
                    f"{fn}: expected a floating {name}, got {m.dtype}.",
                    expected="floating",
                    actual=str(m.dtype),
                )
            if m.device != maps[0].device:
                raise ShapeError(f"{fn}: {name} maps are on {maps[0].device} and {m.device}; use one device.")
        return maps

    def _pooled_terms(
        self,
        pairs: list[V2GPair],
        srcs: list[torch.Tensor],
        dsts: list[torch.Tensor | None],
        alphas: list[torch.Tensor | None],
        work: torch.dtype,
    ) -> tuple[tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor], list[dict[str, torch.Tensor]]]:
        """Sums of ``W rho``, ``W``, weighted pixels and non-finite depths over all pairs (one fused call per size),
        and each pair's trust-gate record."""
        cfg = self.config
        device = srcs[0].device
        groups: dict[tuple[int, int], list[int]] = {}
        for k, p in enumerate(pairs):
            groups.setdefault(
                (self._clips[p.clip_id].given.height, self._clips[p.clip_id].given.width), []
            ).append(k)
        sums: tuple[torch.Tensor, ...] | None = None
        trust: list[dict[str, torch.Tensor]] = []
        for (height, width), members in groups.items():
            grid, homog, lut = self._grids(height, width, device, work)
            weights, targets, ms, bs = [], [], [], []
            for k in members:
                p = pairs[k]
                clip = self._clips[p.clip_id]
                weight, target = clip.records[(p.src, p.dst)].weights_and_target(grid, lut)
                alpha = alphas[k]
                if alpha is not None:
                    weight = torch.where(alpha.detach() >= cfg.min_alpha, weight, 0.0)
                m_all, b_all = clip.geometry(device, work)
                row = clip.rows[(p.src, p.dst)]
                if self._gates_on():  # off (the default): the step pays nothing for the opt-in gates
                    weight = self._trust(
                        p, weight, target, srcs[k], dsts[k], m_all[row], b_all[row], homog, trust
                    )
                weights.append(weight)
                targets.append(target)
                ms.append(m_all[row])
                bs.append(b_all[row])
            cat = (lambda xs: xs[0]) if len(members) == 1 else torch.cat
            stack = (lambda xs: xs[0].unsqueeze(0)) if len(members) == 1 else torch.stack
            depth = cat([srcs[k] for k in members]).to(work)
            rays = (stack(ms) @ homog).view(len(members), 3, height, width)
            offset = stack(bs).view(len(members), 3, 1, 1)
            if all(dsts[k] is None for k in members):
                target_depth = None
            else:
                target_depth = cat(
                    [
                        cast(torch.Tensor, dsts[k]).detach().to(work)
                        if dsts[k] is not None
                        else torch.zeros_like(srcs[k], dtype=work)
                        for k in members
                    ]
                )
            terms = fused_v2g_terms(
                depth,
                rays,
                offset,
                cat(targets),
                cat(weights),
                (height, width),
                target_depth,
                scale=cfg.flow_scale(width),
                beta=cfg.beta,
                occlusion_rtol=cfg.occlusion_rtol,
            )
            sums = terms if sums is None else tuple(a + b for a, b in zip(sums, terms))
        assert sums is not None  # at least one pair
        return sums, trust  # type: ignore[return-value]

    def _info(
        self,
        pairs: list[V2GPair],
        stats: torch.Tensor,
        pixels: int,
        counted: bool,
        has_base: bool,
        source_views: list[torch.Tensor],
    ) -> dict[str, Any]:
        """The info record of one update from its stats vector (the one device-to-host read)."""
        values = stats.tolist()
        raw, count, nonfinite, weight, factor, valid, base, n_valid, n_binds, shares = values[:10]
        gates = dict(zip(TRUST_INFO_KEYS, values[10:]))
        reliability = gates["reliability"]
        raw = (
            raw / reliability if reliability > 0 else raw
        )  # report the raw loss itself; the weight carries R
        clips = {p.clip_id for p in pairs}
        info: dict[str, Any] = {
            "pair": (pairs[0].clip_id, pairs[0].src, pairs[0].dst),
            "num_pairs": len(pairs),
            "base_loss": base if has_base else None,
            "nonfinite_depth": int(nonfinite),
            "nonfinite_teacher": sum(self._clips[c].nonfinite_teacher for c in clips if c in self._clips),
            "valid_fraction": count / pixels,
            "valid_updates": int(n_valid),
            "cap_bind_rate": n_binds / n_valid if n_valid else 0.0,
            "mean_share": shares / n_valid if n_valid else 0.0,
        }
        if len(pairs) > 1:
            info["pairs"] = [(p.clip_id, p.src, p.dst) for p in pairs]
        info.update({k: (v if math.isfinite(v) else None) for k, v in gates.items()})
        reason = None
        if count == 0 and reliability == 0 and (gates["infinity_coverage"] or 0.0) >= 1.0:
            reason = "no trusted pixel: the teacher puts every confident pixel at infinity (infinity rule)"
        elif count == 0 and reliability == 0 and gates["teacher_coverage"] > 0:
            reason = (
                "no trusted pixel: the current geometry explains the restored frames as well as the teacher"
            )
        elif count == 0:
            reason = self._no_pixel_reason(pairs[0], source_views[0])
        elif not math.isfinite(raw):
            reason = "non-finite loss"
        elif has_base and not math.isfinite(base):
            reason = "non-finite base loss: the cap is undefined, so the update is skipped"
            self._warn_once(
                "nan-base",
                f"V2GRegularizer: base_loss is {base}; V2G updates are skipped while it is "
                "not finite (check the host's loss for NaN/inf).",
            )
        elif has_base and base <= 0:
            reason = "base loss <= 0: the cap (0.9 x base) admits no V2G term"
        elif not counted:
            reason = "depth_src does not require grad: reported, not counted"
        if reason is not None or not valid:
            info.update(
                {
                    "skipped": reason or "not counted",
                    "raw_loss": raw if math.isfinite(raw) else 0.0,
                    "weight": 0.0,
                    "effective_weight": 0.0,
                    "cap_scale": 1.0,
                    "capped": False,
                    "term": 0.0,
                    "share": 0.0,
                }
            )
            return info
        weight *= reliability if self.config.reliability_weight else 1.0
        term = weight * raw * factor
        info.update(
            {
                "skipped": None,
                "raw_loss": raw,
                "weight": weight,
                "effective_weight": weight * factor,
                "cap_scale": factor,
                "capped": factor < 1.0,
                "term": term,
                "share": term / base if has_base and base > 0 else 0.0,
            }
        )
        return info

    def _gates_on(self) -> bool:
        cfg = self.config
        return (
            cfg.arbitration_margin is not None
            or cfg.edge_rtol is not None
            or cfg.reliability_weight
            or cfg.infinity_parallax_px is not None
        )

    def _trust(
        self,
        pair: V2GPair,
        weight: torch.Tensor,
        target: torch.Tensor,
        depth_src: torch.Tensor,
        depth_dst: torch.Tensor | None,
        m: torch.Tensor,
        b: torch.Tensor,
        homog: torch.Tensor,
        records: list[dict[str, torch.Tensor]],
    ) -> torch.Tensor:
        """The trust gates of one pair (:func:`v2g.trust_gates`): the gated weight; appends the pair's record."""
        cfg = self.config
        height, width = weight.shape[-2:]
        clip = self._clips[pair.clip_id]
        rays, offset = (m @ homog).view(1, 3, height, width), b.view(1, 3, 1, 1)
        landing, ok = geometry_landing(depth_src.to(weight.dtype), rays, offset, (height, width))
        frame_src = frame_dst = None
        if cfg.arbitration_margin is not None and clip.frames is not None:
            frame_src, frame_dst = (
                clip.frames[i : i + 1].to(weight.device).to(weight.dtype) / 255.0
                for i in (pair.src, pair.dst)
            )
        gated, record = trust_gates(
            weight,
            target,
            landing,
            ok,
            depth_src=depth_src,
            depth_dst=depth_dst,
            frame_src=frame_src,
            frame_dst=frame_dst,
            far=clip.far_at(pair.src, weight.device),
            **cfg.gate_kwargs(),
        )
        records.append(record)
        return gated

    def _no_pairs_reason(self) -> str:
        """Why no pair can be drawn: no clips, another rank's shard, or every pair left out (counted by cause)."""
        if not self._clips:
            return "no clips"
        if self.shard_pairs:
            return "no pairs on this rank"
        clips = self._clips.values()
        zero = sum(c.zero_baseline_pairs for c in clips)
        rotation = sum(c.rotation_only_pairs for c in clips)
        axial = sum(c.axial_pairs for c in clips)
        reason = f"no drawable pairs ({zero} zero baseline, {rotation} rotation only, {axial} axial left out)"
        if axial:
            reason += (
                "; axial pairs (the focus of expansion inside the frame) are drawn with "
                "V2GConfig(axial_extent=None)"
            )
        return reason

    def _no_pixel_reason(self, pair: V2GPair, depth: torch.Tensor) -> str:
        """Why a pair had no pixel of positive weight: no depth, poses that put it behind or outside, or the masks."""
        positive = torch.isfinite(depth) & (depth > 0)
        if not bool(positive.any()):
            if bool((depth < 0).any()):
                return (
                    "no valid pixel: depth_src is negative; V2G needs camera z-depth > 0 (a renderer with OpenGL "
                    "axes gives -z: pass its negation), not inverse depth or disparity"
                )
            return (
                "no valid pixel: depth_src has no finite positive value (the renderer saw nothing from "
                "pair.cameras_src; check that poses are world-to-camera in OpenCV axes (Cameras.from_c2w / "
                "from_opengl_c2w))"
            )
        clip = self._clips[pair.clip_id]
        _, valid_g = geometry_induced_flow(
            depth.to("cpu", torch.float64), clip.cameras[pair.src], clip.cameras[pair.dst]
        )
        if not bool(valid_g.any()):
            return (
                "no valid pixel (no geometrically valid pixel: check that poses are world-to-camera in OpenCV "
                "axes, not camera-to-world or OpenGL axes (use Cameras.from_c2w / from_opengl_c2w), and that "
                "depth is camera z-depth, not inverse depth or ray length)"
            )
        return "no valid pixel (the teacher, alpha and occlusion masks leave none)"

    def step(
        self,
        render_depth: RenderDepthFn | None = None,
        base_loss: torch.Tensor | float | None = None,
        *,
        num_pairs: int = 1,
        source: tuple[str, int] | None = None,
        sync: bool = True,
        batched_render: bool = False,
    ) -> V2GOutput:
        """One V2G update: draw pairs, render their depths, return the weighted loss (never calls backward()).

        Args:
            render_depth: ``fn(cameras, requires_grad) -> depth`` or ``(depth, alpha)`` (camera z-depth at the clip's
                resolution). The source views are rendered with gradients, the targets under ``no_grad``. When
                None, the ``v2g_render_depth`` hook provides the depth.
            base_loss: the host's base reconstruction loss (for the 0.9 cap).
            num_pairs: pairs in this update: their losses are pooled into one term with one cap and one warm-up
                tick (calling ``step`` K times instead would apply K caps and advance the warm-up K times).
            source: ``(clip_id, t)``: the first pair starts at frame t of that clip (see :meth:`sample_pairs`).
            sync: False defers building ``info`` to its first access (no device-to-host read in the step).
            batched_render: call ``render_depth`` once with all K source cameras (and once with the targets),
                expecting (K, 1, H, W); needs the pairs to share one image size. Default: one call per view.
        """
        pairs = self.sample_pairs(num_pairs, source=source)
        if not pairs:
            return self._skip(self._no_pairs_reason(), sync=sync)
        render = render_depth if render_depth is not None else self._hook_render
        if batched_render and len({(p.cameras_src.height, p.cameras_src.width) for p in pairs}) == 1:
            src_cams = Cameras.cat([p.cameras_src for p in pairs])
            dst_cams = Cameras.cat([p.cameras_dst for p in pairs])
            depth_src, alpha_src = split_depth_result(
                "V2GRegularizer.step", "render_depth", render(src_cams, True)
            )
            if depth_src is None:
                raise ShapeError(
                    "V2GRegularizer.step: render_depth returned None for the source views; it must "
                    f"return the ({len(pairs)}, 1, H, W) depth of the given cameras."
                )
            with torch.no_grad():
                depth_dst, _ = split_depth_result(
                    "V2GRegularizer.step", "render_depth", render(dst_cams, False)
                )
            return self.loss_from_depths(
                pairs, depth_src, depth_dst, alpha_src=alpha_src, base_loss=base_loss, sync=sync
            )
        sources, alphas, targets = [], [], []
        for p in pairs:
            depth, alpha = split_depth_result(
                "V2GRegularizer.step", "render_depth", render(p.cameras_src, True)
            )
            if depth is None:
                raise ShapeError(
                    "V2GRegularizer.step: render_depth returned None for the source view; it must "
                    "return the (1, 1, H, W) depth of the given cameras."
                )
            with torch.no_grad():
                target, _ = split_depth_result(
                    "V2GRegularizer.step", "render_depth", render(p.cameras_dst, False)
                )
            sources.append(depth)
            alphas.append(alpha)
            targets.append(target)
        have_alpha = [a is not None for a in alphas]
        alpha_arg = (
            None
            if not any(have_alpha)
            else [a if a is not None else torch.ones_like(s) for a, s in zip(alphas, sources)]
        )
        target_arg = (
            None
            if all(t is None for t in targets)
            else [t if t is not None else torch.zeros_like(s).detach() for t, s in zip(targets, sources)]
        )
        return self.loss_from_depths(
            pairs, sources, target_arg, alpha_src=alpha_arg, base_loss=base_loss, sync=sync
        )

    def _hook_render(self, cameras: Cameras, requires_grad: bool) -> Any:
        result = None
        if self.plugin_manager is not None:
            result = self.plugin_manager.hook.v2g_render_depth(cameras=cameras, requires_grad=requires_grad)
        if result is None:
            raise ConfigError(
                "V2GRegularizer.step: no render_depth given and no plugin implements "
                "v2g_render_depth; pass render_depth=fn(cameras, requires_grad)."
            )
        return result

    # -- plugin side: answers the host's lifecycle hooks ----------------------------------------------------------
    @hookimpl
    def v2g_clip_restored(self, frames: torch.Tensor, cameras: Cameras, clip_id: str) -> None:
        self.add_clip(frames, cameras, clip_id=clip_id)

    @hookimpl
    def v2g_pseudo_views_reset(self) -> None:
        self.clear()

    @hookimpl
    def v2g_before_backward(self, base_loss: torch.Tensor, render_depth: Any) -> torch.Tensor:
        return self.step(render_depth=render_depth, base_loss=base_loss).loss

    # -- checkpoints ----------------------------------------------------------------------------------------------
    def state_dict(self, *, include_cache: bool | None = None) -> dict[str, Any]:
        """Counters, sampler state, the drawable pairs and each clip's pair list; the teacher cache on request.

        Args:
            include_cache: True: every clip's cameras and teacher records (large: 328 MB per 49-frame 480 x 720
                clip); False: none (the host re-adds the clips after :meth:`load_state_dict`, see
                :attr:`pending_clips`); None (default): included while the cache is at most
                ``checkpoint_cache_bytes`` (64 MiB).

        Returns:
            Plain tensors and Python values, safe for ``torch.load(weights_only=True)``; no device is baked in.
        """
        if include_cache is None:
            include_cache = self.cache_nbytes() <= self.checkpoint_cache_bytes
        tally = self._tally.tolist()
        state: dict[str, Any] = {
            "version": _STATE_VERSION,
            "config": self.config.to_dict(),
            "steps": self.steps,
            "valid_updates": int(tally[0]),
            "cap_binds": int(tally[1]),
            "share_sum": float(tally[2]),
            "generator": self._generator.get_state(),
            "draws": self._draws,
            "rank": self.rank,
            "world_size": self.world_size,
            "candidates": list(self._candidates),
            "clip_pairs": {cid: [[i, j] for (i, j) in c.records] for cid, c in self._clips.items()},
        }
        state["clip_pairs"].update(
            {cid: [[i, j] for (i, j) in keys] for cid, keys in self._pending.items() if keys is not None}
        )
        if include_cache:
            state["clips"] = {
                cid: {
                    "K": c.cameras.K,
                    "w2c": c.cameras.w2c,
                    "height": c.cameras.height,
                    "width": c.cameras.width,
                    "device": str(c.given.device),
                    "dtype": str(c.given.dtype).removeprefix("torch."),
                    "pairs": [[i, j] for (i, j) in c.records],
                    "flows": [r.flow for r in c.records.values()],
                    "codes": [r.code for r in c.records.values()],
                    "nonfinite_teacher": c.nonfinite_teacher,
                    "zero_baseline_pairs": c.zero_baseline_pairs,
                    "rotation_only_pairs": c.rotation_only_pairs,
                    "axial_pairs": c.axial_pairs,
                    "frames": c.frames,  # uint8, kept for the arbitration (None when it is off)
                    "far": c.far,  # bool, the infinity rule's mask (None when it is off)
                    "teacher_width": c.teacher_width,
                }
                for cid, c in self._clips.items()
            }
        return state

    def load_state_dict(
        self, state: dict[str, Any], *, map_location: torch.device | str | None = None
    ) -> None:
        """Restores :meth:`state_dict`, on any machine.

        Args:
            state: from :meth:`state_dict` (version 1 or 2).
            map_location: device for the restored clips' cameras (default: the saved device if this machine has it,
                else the CPU), so a CUDA checkpoint loads on a CPU machine.

        Without a cache in ``state``, the clips it lists become :attr:`pending_clips` (clips already re-added with the
        same pairs are kept): re-add each with :meth:`add_clip` (same frames, cameras and id) before the next step.
        Under DDP every rank may load the same checkpoint (usually rank 0's): its draws continue from (seed, rank,
        draw), and a rank other than the writer re-adds its clips to compute its own shard.
        """
        version = state.get("version")
        if version not in (1, _STATE_VERSION):
            raise ConfigError(
                f"V2GRegularizer.load_state_dict: unsupported state version {version!r} "
                f"(expected {_STATE_VERSION})."
            )
        if V2GConfig.from_dict(state["config"]) != self.config:
            raise ConfigError(
                "V2GRegularizer.load_state_dict: the checkpoint was made with another V2GConfig; "
                "build the regularizer with V2GConfig.from_dict(state['config'])."
            )
        self.steps = int(state["steps"])
        self._tally = torch.tensor(
            [float(state["valid_updates"]), float(state["cap_binds"]), float(state["share_sum"])],
            dtype=torch.float64,
        )
        self._generator.set_state(state["generator"].cpu())
        self._draws = int(state.get("draws", 0))
        foreign = self.shard_pairs and int(state.get("rank", self.rank)) != self.rank
        if "clips" in state and not foreign:
            self.clear()
            for cid, c in state["clips"].items():
                cams = Cameras(c["K"].cpu(), c["w2c"].cpu(), c["height"], c["width"])
                keys = [(int(i), int(j)) for i, j in c["pairs"]]
                store = self._cache.open_clip(cid, len(keys), c["height"], c["width"])
                for key, flow, code in zip(keys, c["flows"], c["codes"]):
                    store.put(key, TeacherRecord(flow.cpu(), code.cpu()))
                projection, offset = (
                    _pair_projection(cams[[i for i, _ in keys]], cams[[j for _, j in keys]])
                    if keys
                    else (torch.zeros(0, 3, 3, dtype=torch.float64), torch.zeros(0, 3, dtype=torch.float64))
                )
                given = cams.to(_resolve_device(c["device"], map_location), getattr(torch, c["dtype"]))
                far, teacher_width = c.get("far"), c.get("teacher_width")
                if far is None and self.config.infinity_parallax_px is not None:
                    # a checkpoint from before the rule (its config reads back with the rule's default on)
                    if teacher_width is None:
                        self._warn_once(
                            f"teacher_width:{cid}",
                            f"V2GRegularizer.load_state_dict: clip {cid!r} has no infinity mask and no record of "
                            "its teacher's frame width; the mask is rebuilt from its cached flows assuming the "
                            "teacher saw frames of the render width (re-add the clip with add_clip for the exact "
                            "mask).",
                        )
                    far = self._far_mask(
                        store.records, keys, projection, offset, cams, teacher_width or c["width"]
                    )
                self._clips[cid] = _Clip(
                    cams,
                    given,
                    store.records,
                    {k: r for r, k in enumerate(keys)},
                    projection,
                    offset,
                    int(c["nonfinite_teacher"]),
                    int(c["zero_baseline_pairs"]),
                    int(c.get("rotation_only_pairs", 0)),
                    {},
                    c.get("frames"),
                    far,
                    None if teacher_width is None else int(teacher_width),
                    int(c.get("axial_pairs", 0)),
                )
            self._candidates = [(str(c), int(i), int(j)) for c, i, j in state["candidates"]]
        elif "clip_pairs" in state:
            # another rank's checkpoint lists its own shard: this rank re-adds its clips and computes its own
            listed = {
                cid: None if foreign else [(int(i), int(j)) for i, j in pairs]
                for cid, pairs in state["clip_pairs"].items()
            }
            for cid in list(self._clips):
                if cid not in listed or listed[cid] not in (None, list(self._clips[cid].records)):
                    del self._clips[cid]
                    self._cache.drop(cid)
            self._pending = {cid: keys for cid, keys in listed.items() if cid not in self._clips}
            self._clip_order = list(listed)
            self._apply_order(self._clip_order)
        self._by_source = None
