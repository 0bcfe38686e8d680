"""``V2GRegularizer``: the one stateful object of the core.

It stores restored clips as compact teacher records, draws one frame pair per step (inside one clip, stride 1 or 2),
computes the reliability-weighted V2G loss from rendered depths, and applies the warm-up and the cap. It never calls
``backward()`` or an optimizer.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import pluggy
import torch

from v2g._checks import check_map
from v2g.cache import TeacherRecord, weight_table
from v2g.cameras import Cameras
from v2g.config import V2GConfig
from v2g.errors import ConfigError, ShapeError
from v2g._fused import fused_v2g_loss
from v2g.flow import geometry_induced_flow, homogeneous_grid, pair_rays, pixel_grid
from v2g.hookspecs import hookimpl
from v2g.masks import teacher_reliability
from v2g.reliability import geometry_landing, trust_gates
from v2g.resolution import resample_flow, resize_frames
from v2g.schedule import cap_scale, warmup_weight
from v2g.teacher import DISTeacher, FlowTeacher

__all__ = ["RenderDepthFn", "V2GOutput", "V2GPair", "V2GRegularizer"]

RenderDepthFn = Callable[[Cameras, bool], Any]
"""``fn(cameras, requires_grad) -> depth (B,1,H,W)`` or ``(depth, alpha)``: camera z-depth (and alpha) at the clip's
resolution; with ``requires_grad=False`` it may run under ``torch.no_grad``."""

_STATE_VERSION = 1
_TEACHER_CHUNK = 8  # pairs per teacher / reliability call: bounds memory at 480 x 720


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


@dataclass
class V2GOutput:
    """Result of one V2G update.

    Attributes:
        loss: scalar tensor to add to the host's loss: ``cap_scale * weight * raw_loss`` (a differentiable zero when
            the update was skipped).
        info: record for logging: ``skipped`` (None or the reason), ``pair`` (clip_id, src, dst), ``raw_loss``,
            ``weight`` (lambda after warm-up, times the reliability R with ``reliability_weight``),
            ``effective_weight`` (``weight * cap_scale``), ``cap_scale``, ``capped``, ``term``, ``base_loss``,
            ``share`` (term / base loss), ``valid_fraction``, ``valid_updates``, ``nonfinite_depth``,
            ``cap_bind_rate`` and ``mean_share`` (over all valid updates so far); the trust gates' record
            (:func:`v2g.trust_gates`): ``teacher_coverage``, ``geometry_coverage``, ``edge_coverage``,
            ``arbitration_coverage``, ``residual_teacher``, ``residual_geometry``, ``reliability``.
    """

    loss: torch.Tensor
    info: dict[str, Any] = field(default_factory=dict)


@dataclass
class _Clip:
    cameras: Cameras  # on the CPU, float64
    given: tuple[torch.device, torch.dtype]  # device and dtype the host gave; drawn pairs come back in them
    records: dict[tuple[int, int], TeacherRecord]
    nonfinite_teacher: int
    zero_baseline_pairs: int
    frames: torch.Tensor | None = None  # (T, 3, H, W) uint8 restored frames on the render grid (arbitration only)


def _relative_motion(cameras: Cameras, i: int, j: int) -> tuple[float, float]:
    """(centre distance, rotation angle in rad) between cameras i and j."""
    rel = cameras.w2c[j] @ cameras.c2w[i]
    cos = ((torch.trace(rel[:3, :3]) - 1.0) / 2.0).clamp(-1.0, 1.0)
    return float(torch.linalg.vector_norm(cameras.centers[i] - cameras.centers[j])), float(torch.arccos(cos))


def _split_render(result: Any, name: str) -> tuple[torch.Tensor | None, torch.Tensor | None]:
    if result is None or isinstance(result, torch.Tensor):
        return result, None
    if isinstance(result, (tuple, list)) and 1 <= len(result) <= 2:
        return result[0], (result[1] if len(result) == 2 else None)
    raise ShapeError(f"V2GRegularizer.step: {name} must return depth or (depth, alpha), got {type(result).__name__}.")


class V2GRegularizer:
    """Adds V2G flow distillation to any trainer.

    Args:
        config: numbers of the method (defaults: the paper's).
        teacher: flow estimator (default :class:`v2g.DISTeacher`, works offline).
        plugin_manager: optional pluggy manager whose first-result hooks may replace the teacher, the pair
            selection or the depth source, and whose ``v2g_after_step`` receives every info record. The regularizer
            is itself a plugin: ``pm.register(reg)`` makes it answer the host's lifecycle hooks.

    Example:
        >>> reg = V2GRegularizer()
        >>> reg.add_clip(frames, cameras, clip_id="round0/clip0")   # (T,3,H,W) in [0,1], T cameras at H x W
        >>> out = reg.step(render_depth=lambda cams, grad: render(cams), base_loss=loss)
        >>> (loss + out.loss).backward()
    """

    def __init__(self, config: V2GConfig | None = None, *, teacher: FlowTeacher | None = None,
                 plugin_manager: pluggy.PluginManager | None = None) -> None:
        if config is not None and not isinstance(config, V2GConfig):
            raise ConfigError(f"V2GRegularizer: expected config to be a V2GConfig, got {type(config).__name__}.")
        self.config = config or V2GConfig()
        self.teacher: FlowTeacher = teacher if teacher is not None else DISTeacher()
        self.plugin_manager = plugin_manager
        self._clips: dict[str, _Clip] = {}
        self._candidates: list[tuple[str, int, int]] = []
        self._generator = torch.Generator().manual_seed(self.config.seed)
        self.steps = 0
        self.valid_updates = 0
        self._cap_binds = 0
        self._share_sum = 0.0
        self._grid_cache: dict[tuple[Any, ...], tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = {}

    # -- clips ---------------------------------------------------------------------------------------------------
    def clear(self) -> None:
        """Drops every stored clip (the host replaced its pseudo-views). Counters and the RNG continue."""
        self._clips.clear()
        self._candidates.clear()

    @property
    def clip_ids(self) -> list[str]:
        return list(self._clips)

    @property
    def num_pairs(self) -> int:
        """Number of drawable directed pairs."""
        return len(self._candidates)

    def cache_nbytes(self) -> int:
        """Bytes held by the teacher cache (CPU)."""
        frames = sum(c.frames.numel() for c in self._clips.values() if c.frames is not None)
        return frames + sum(r.nbytes for c in self._clips.values() for r in c.records.values())

    def _teacher(self, frames: torch.Tensor, index_a: list[int], index_b: list[int]) -> torch.Tensor:
        """Flows frames[index_a[k]] -> frames[index_b[k]]: a plugin's, else the teacher's (``pairwise`` if it has
        one, so that per-frame preprocessing is shared by the pairs)."""
        ia = torch.tensor(index_a, device=frames.device)
        ib = torch.tensor(index_b, device=frames.device)
        if self.plugin_manager is not None:
            flow = self.plugin_manager.hook.v2g_teacher_flow(images_a=frames[ia], images_b=frames[ib])
            if flow is not None:
                return flow
        pairwise = getattr(self.teacher, "pairwise", None)
        if callable(pairwise):
            return pairwise(frames, index_a, index_b)
        return self.teacher(frames[ia], frames[ib])

    def add_clip(self, frames: torch.Tensor, cameras: Cameras, clip_id: str | None = None) -> str:
        """Stores one restored clip: computes its teacher flows (all pairs, both directions) and caches them on CPU.

        Args:
            frames: (T, 3, H, W) restored frames in [0, 1], in trajectory order (any device; they are not kept).
            cameras: T cameras at H x W.
            clip_id: identifier; default ``"clip<k>"``. Adding an existing id replaces that clip.

        Returns:
            The clip id.
        """
        fn = "V2GRegularizer.add_clip"
        frames = check_map(fn, "frames", frames, 3)
        if not isinstance(cameras, Cameras):
            raise ConfigError(f"{fn}: expected cameras to be v2g.Cameras, got {type(cameras).__name__}.")
        count, _, fine_h, fine_w = frames.shape
        if len(cameras) != count:
            raise ShapeError(f"{fn}: {count} frames but {len(cameras)} cameras.", expected=count,
                             actual=len(cameras))
        # -- the teacher at the restorer's resolution: frames may be larger than the cameras' (render) grid ------
        height, width = cameras.height, cameras.width
        if fine_h < height or fine_w < width:
            raise ShapeError(f"{fn}: frames are {fine_h}x{fine_w} but cameras are for {height}x{width}; frames "
                             f"may be larger than the render grid (the teacher runs at their size), never smaller; "
                             f"use cameras.resize({fine_h}, {fine_w}).",
                             expected=(height, width), actual=(fine_h, fine_w))
        clip_id = clip_id if clip_id is not None else f"clip{len(self._clips)}"
        if clip_id in self._clips:
            self._candidates = [c for c in self._candidates if c[0] != clip_id]
        cams = cameras.to(device="cpu", dtype=torch.float64)
        cfg = self.config
        scale = cfg.flow_scale(width)
        pairs: list[tuple[int, int]] = []
        zero_baseline = 0
        for stride in cfg.strides:
            for i in range(count - stride):
                dist, angle = _relative_motion(cams, i, i + stride)
                if dist < cfg.min_baseline and angle < 1e-6:
                    zero_baseline += 1
                    continue
                pairs.append((i, i + stride))
        records: dict[tuple[int, int], TeacherRecord] = {}
        nonfinite = 0
        frames = frames.detach().float()
        for start in range(0, len(pairs), _TEACHER_CHUNK):
            chunk = pairs[start:start + _TEACHER_CHUNK]
            firsts, seconds = [p[0] for p in chunk], [p[1] for p in chunk]
            flows = self._teacher(frames, firsts + seconds, seconds + firsts).detach().float().cpu()
            flows = resample_flow(flows, height, width)
            nonfinite += int((~torch.isfinite(flows)).sum())
            fw, bw = flows[: len(chunk)], flows[len(chunk):]
            rel_kwargs = dict(max_flow=cfg.max_flow_px / scale, cycle_ratio=cfg.cycle_ratio,
                              min_confidence=cfg.min_confidence, cycle_sigma_ratio=cfg.cycle_sigma,
                              magnitude_sigma=cfg.magnitude_sigma_px / scale)
            valid_f, conf_f = teacher_reliability(fw, bw, **rel_kwargs)
            valid_b, conf_b = (teacher_reliability(bw, fw, **rel_kwargs) if cfg.bidirectional else (None, None))
            for k, (i, j) in enumerate(chunk):
                records[(i, j)] = TeacherRecord.pack(fw[k], valid_f[k], conf_f[k])
                if cfg.bidirectional:
                    records[(j, i)] = TeacherRecord.pack(bw[k], valid_b[k], conf_b[k])
        kept = None
        if cfg.arbitration_margin is not None:  # the arbitration reads the restored frames at step time
            kept = (resize_frames(frames, height, width).clamp(0, 1) * 255).round().to(torch.uint8).cpu()
        self._clips[clip_id] = _Clip(cams, (cameras.device, cameras.dtype), records, nonfinite, zero_baseline,
                                     kept)
        self._candidates.extend((clip_id, i, j) for (i, j) in records)
        return clip_id

    def clip_stats(self, clip_id: str) -> dict[str, Any]:
        """Per-clip facts: number of directed pairs, mean teacher coverage, non-finite teacher values, skipped pairs."""
        clip = self._clips[clip_id]
        coverage = [float((r.code > 0).float().mean()) for r in clip.records.values()]
        return {"pairs": len(clip.records), "teacher_coverage": sum(coverage) / max(len(coverage), 1),
                "nonfinite_teacher": clip.nonfinite_teacher, "zero_baseline_pairs": clip.zero_baseline_pairs}

    # -- pairs ---------------------------------------------------------------------------------------------------
    def sample_pair(self) -> V2GPair | None:
        """Draws this step's directed pair (uniform over all stored pairs, or by the ``v2g_select_pair`` hook).

        Returns None when no clip is stored. Each call advances the sampler, so call it once per step.
        """
        if not self._candidates:
            return None
        choice = None
        if self.plugin_manager is not None:
            choice = self.plugin_manager.hook.v2g_select_pair(candidates=list(self._candidates),
                                                              generator=self._generator, step=self.steps)
        if choice is None:
            k = int(torch.randint(len(self._candidates), (1,), generator=self._generator))
            choice = self._candidates[k]
        clip_id, i, j = choice
        if clip_id not in self._clips or (i, j) not in self._clips[clip_id].records:
            raise ConfigError(f"V2GRegularizer.sample_pair: the selected pair {choice!r} is not a stored pair.")
        clip = self._clips[clip_id]
        device, dtype = clip.given
        return V2GPair(clip_id, i, j, clip.cameras[i].to(device, dtype), clip.cameras[j].to(device, dtype))

    # -- losses --------------------------------------------------------------------------------------------------
    def _grids(self, height: int, width: int, device: torch.device, dtype: torch.dtype
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Pixel grid, homogeneous grid and confidence-weight table, cached per size, device and dtype."""
        key = (height, width, str(device), dtype)
        if key not in self._grid_cache:
            self._grid_cache[key] = (pixel_grid(height, width, device=device, dtype=dtype),
                                     homogeneous_grid(height, width, device=device, dtype=dtype),
                                     weight_table(self.config.gamma, device=device, dtype=dtype))
        return self._grid_cache[key]

    def _finish(self, loss: torch.Tensor, info: dict[str, Any]) -> V2GOutput:
        self.steps += 1
        info["valid_updates"] = self.valid_updates
        info["cap_bind_rate"] = self._cap_binds / self.valid_updates if self.valid_updates else 0.0
        info["mean_share"] = self._share_sum / self.valid_updates if self.valid_updates else 0.0
        if self.plugin_manager is not None:
            self.plugin_manager.hook.v2g_after_step(info=info)
        return V2GOutput(loss, info)

    def _skip(self, reason: str, like: torch.Tensor | None = None, **extra: Any) -> V2GOutput:
        zero = (like * 0.0).sum() if like is not None else torch.zeros(())
        info = {"skipped": reason, "raw_loss": 0.0, "weight": 0.0, "cap_scale": 1.0, "capped": False, "term": 0.0,
                "share": 0.0, "valid_fraction": 0.0, **extra}
        return self._finish(zero, info)

    def loss_from_depths(self, pair: V2GPair, depth_src: torch.Tensor, depth_dst: torch.Tensor | None = None, *,
                         alpha_src: torch.Tensor | None = None, base_loss: torch.Tensor | float | None = None
                         ) -> V2GOutput:
        """The V2G update for a drawn pair from depths the host already rendered (the lower layer of :meth:`step`).

        Args:
            pair: from :meth:`sample_pair`.
            depth_src: (1, 1, H, W) differentiable camera z-depth of ``pair.cameras_src`` at the clip's resolution.
            depth_dst: (1, 1, H, W) z-depth of ``pair.cameras_dst`` (detached; masks occlusions), optional.
            alpha_src: (1, 1, H, W) rendered alpha of the source view; pixels below ``config.min_alpha`` are masked.
            base_loss: the host's base reconstruction loss this step, for the cap (None: no cap).

        Returns:
            :class:`V2GOutput`; NaN/inf depths are masked out and counted in ``info["nonfinite_depth"]``.
        """
        fn = "V2GRegularizer.loss_from_depths"
        cfg = self.config
        depth_src = check_map(fn, "depth_src", depth_src, 1)
        device = depth_src.device
        record = self._clips[pair.clip_id].records[(pair.src, pair.dst)]
        height, width = record.flow.shape[-2:]
        if tuple(depth_src.shape) != (1, 1, height, width):
            raise ShapeError(f"{fn}: expected depth_src of shape (1, 1, {height}, {width}) (the clip's frames), got "
                             f"{tuple(depth_src.shape)}; render at pair.cameras_src's resolution.",
                             expected=(1, 1, height, width), actual=tuple(depth_src.shape))
        base = None
        if base_loss is not None:
            base = float(base_loss.detach()) if isinstance(base_loss, torch.Tensor) else float(base_loss)
        pair_info: dict[str, Any] = {"pair": (pair.clip_id, pair.src, pair.dst), "base_loss": base,
                                     "nonfinite_teacher": self._clips[pair.clip_id].nonfinite_teacher}
        if depth_dst is not None:
            depth_dst = check_map(fn, "depth_dst", depth_dst, 1)
            if tuple(depth_dst.shape) != (1, 1, height, width):
                raise ShapeError(f"{fn}: expected depth_dst of shape (1, 1, {height}, {width}), got "
                                 f"{tuple(depth_dst.shape)}.", expected=(1, 1, height, width),
                                 actual=tuple(depth_dst.shape))
            depth_dst = depth_dst.detach().to(depth_src.dtype)
        cam_src = pair.cameras_src.to(device=device, dtype=depth_src.dtype)
        cam_dst = pair.cameras_dst.to(device=device, dtype=depth_src.dtype)
        grid, homog, lut = self._grids(height, width, device, depth_src.dtype)
        teacher_weight, target = record.weights_and_target(grid, lut)
        if alpha_src is not None:
            alpha_src = check_map(fn, "alpha_src", alpha_src, 1)
            teacher_weight = torch.where(alpha_src.detach() >= cfg.min_alpha, teacher_weight, 0.0)
        rays, offset = pair_rays(cam_src, cam_dst, homog=homog)
        reliability, trust_info = self._trust(pair, teacher_weight, target, depth_src, depth_dst, rays, offset)
        teacher_weight = trust_info.pop("weight")
        pair_info.update(trust_info)
        raw, count, nonfinite = fused_v2g_loss(depth_src, rays, offset, target, teacher_weight, (height, width), depth_dst,
                                    scale=cfg.flow_scale(width), beta=cfg.beta, eps=cfg.eps,
                                    occlusion_rtol=cfg.occlusion_rtol)
        pair_info["nonfinite_depth"] = int(nonfinite)
        valid_fraction = float(count) / (height * width)
        if valid_fraction == 0.0 and pair_info.get("reliability", 1.0) == 0.0 and pair_info["teacher_coverage"] > 0:
            return self._skip("no trusted pixel: the current geometry explains the restored frames as well as the "
                              "teacher", raw, **pair_info)
        if valid_fraction == 0.0:
            _, valid_g = geometry_induced_flow(depth_src.detach(), cam_src, cam_dst)
            behind = "" if bool(valid_g.any()) else (
                " (no geometrically valid pixel: check that poses are world-to-camera in OpenCV axes, not "
                "camera-to-world or OpenGL axes (use Cameras.from_c2w / from_opengl_c2w), and that depth is camera "
                "z-depth, not inverse depth or ray length)")
            return self._skip("no valid pixel" + behind, raw, **pair_info)
        raw_value = float(raw.detach())
        if not math.isfinite(raw_value):
            return self._skip("non-finite loss", None, **pair_info)
        self.valid_updates += 1
        lam = warmup_weight(self.valid_updates, lambda_v2g=cfg.lambda_v2g, warmup_updates=cfg.warmup_updates)
        lam *= reliability
        term_value = lam * raw_value
        factor = cap_scale(term_value, base, cap_ratio=cfg.cap_ratio)
        capped = factor < 1.0
        self._cap_binds += int(capped)
        share = term_value * factor / base if base else 0.0
        self._share_sum += share
        info = {"skipped": None, "raw_loss": raw_value, "weight": lam, "effective_weight": lam * factor,
                "cap_scale": factor, "capped": capped,
                "term": term_value * factor, "share": share, "valid_fraction": valid_fraction, **pair_info}
        return self._finish(raw * (lam * factor), info)

    def _trust(self, pair: V2GPair, teacher_weight: torch.Tensor, target: torch.Tensor, depth_src: torch.Tensor,
               depth_dst: torch.Tensor | None, rays: torch.Tensor, offset: torch.Tensor
               ) -> tuple[float, dict[str, Any]]:
        """The trust gates of one pair (:func:`v2g.trust_gates`): R (1 without ``reliability_weight``) and the info
        record with the gated weight under ``"weight"``."""
        cfg = self.config
        height, width = teacher_weight.shape[-2:]
        clip = self._clips[pair.clip_id]
        landing, ok = geometry_landing(depth_src, rays, offset, (height, width))
        frames = {}
        if cfg.arbitration_margin is not None and clip.frames is not None:
            frames = {k: clip.frames[i:i + 1].to(depth_src.device).to(depth_src.dtype) / 255.0
                      for k, i in (("frame_src", pair.src), ("frame_dst", pair.dst))}
        weight, reliability, info = trust_gates(
            teacher_weight, target, landing, ok, depth_src=depth_src, depth_dst=depth_dst,
            arbitration_margin=cfg.arbitration_margin, arbitration_window=cfg.arbitration_window,
            edge_rtol=cfg.edge_rtol, edge_radius=cfg.edge_radius, **frames)
        info["weight"] = weight
        return (reliability if cfg.reliability_weight else 1.0), info

    def step(self, render_depth: RenderDepthFn | None = None, base_loss: torch.Tensor | float | None = None
             ) -> V2GOutput:
        """One V2G update: draw a pair, render its depths, return the weighted loss (never calls backward()).

        Args:
            render_depth: ``fn(cameras, requires_grad) -> depth`` or ``(depth, alpha)`` (B = 1, camera z-depth at
                the clip's resolution). The source view is rendered with gradients, the target under ``no_grad``.
                When None, the ``v2g_render_depth`` hook provides the depth.
            base_loss: the host's base reconstruction loss (for the 0.9 cap).
        """
        pair = self.sample_pair()
        if pair is None:
            return self._skip("no clips")
        render = render_depth if render_depth is not None else self._hook_render
        depth_src, alpha_src = _split_render(render(pair.cameras_src, True), "render_depth")
        if depth_src is None:
            raise ShapeError("V2GRegularizer.step: render_depth returned None for the source view; it must return "
                             "the (1, 1, H, W) depth of the given cameras.")
        with torch.no_grad():
            depth_dst, _ = _split_render(render(pair.cameras_dst, False), "render_depth")
        return self.loss_from_depths(pair, depth_src, depth_dst, alpha_src=alpha_src, base_loss=base_loss)

    def _hook_render(self, cameras: Cameras, requires_grad: bool) -> Any:
        result = None
        if self.plugin_manager is not None:
            result = self.plugin_manager.hook.v2g_render_depth(cameras=cameras, requires_grad=requires_grad)
        if result is None:
            raise ConfigError("V2GRegularizer.step: no render_depth given and no plugin implements "
                              "v2g_render_depth; pass render_depth=fn(cameras, requires_grad).")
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
    def state_dict(self, *, include_cache: bool = True) -> dict[str, Any]:
        """Counters, sampler RNG and (by default) the stored clips with their teacher cache, as plain tensors."""
        state: dict[str, Any] = {
            "version": _STATE_VERSION, "config": self.config.to_dict(), "steps": self.steps,
            "valid_updates": self.valid_updates, "cap_binds": self._cap_binds, "share_sum": self._share_sum,
            "generator": self._generator.get_state(), "candidates": list(self._candidates),
        }
        if include_cache:
            state["clips"] = {
                cid: {"K": c.cameras.K, "w2c": c.cameras.w2c, "height": c.cameras.height, "width": c.cameras.width,
                      "device": str(c.given[0]), "dtype": str(c.given[1]).removeprefix("torch."),
                      "pairs": [[i, j] for (i, j) in c.records],
                      "flows": [r.flow for r in c.records.values()], "codes": [r.code for r in c.records.values()],
                      "nonfinite_teacher": c.nonfinite_teacher, "zero_baseline_pairs": c.zero_baseline_pairs,
                      **({"frames": c.frames} if c.frames is not None else {})}
                for cid, c in self._clips.items()}
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restores :meth:`state_dict`; without a cache in ``state`` the stored clips are kept as they are."""
        if state.get("version") != _STATE_VERSION:
            raise ConfigError(f"V2GRegularizer.load_state_dict: unsupported state version {state.get('version')!r} "
                              f"(expected {_STATE_VERSION}).")
        if V2GConfig.from_dict(state["config"]) != self.config:
            raise ConfigError("V2GRegularizer.load_state_dict: the checkpoint was made with another V2GConfig; "
                              f"build the regularizer with V2GConfig.from_dict(state['config']).")
        self.steps = int(state["steps"])
        self.valid_updates = int(state["valid_updates"])
        self._cap_binds = int(state["cap_binds"])
        self._share_sum = float(state["share_sum"])
        self._generator.set_state(state["generator"])
        if "clips" in state:
            self._clips = {}
            for cid, c in state["clips"].items():
                cams = Cameras(c["K"], c["w2c"], c["height"], c["width"])
                records = {(int(i), int(j)): TeacherRecord(f, k)
                           for (i, j), f, k in zip(c["pairs"], c["flows"], c["codes"])}
                given = (torch.device(c["device"]), getattr(torch, c["dtype"]))
                self._clips[cid] = _Clip(cams, given, records, int(c["nonfinite_teacher"]), int(c["zero_baseline_pairs"]),
                                        c.get("frames"))
            self._candidates = [(str(c), int(i), int(j)) for c, i, j in state["candidates"]]
