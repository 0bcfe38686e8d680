"""Pose-drift guard: split restored clips at frame pairs whose teacher flow disagrees globally with the geometry.

V2G trusts the host's cameras: the student flow is induced by the rendered depth *and the known poses*. Video models
do not always follow the requested trajectory (ViewCrafter issue #47: generated frames drift slightly from the input
poses). A drifted frame's teacher flow then differs from the geometry-induced flow by a near-global offset (a rotation
error shifts every pixel alike), which no depth can explain; V2G would bend the geometry to absorb it.

:class:`PoseDriftGuard` tests each consecutive pair (i, i + 1) of a clip at capture time, with the current geometry:
the offset ``o = median over valid pixels of (F_teacher - F_geometry)`` (per component; robust to local depth errors,
which scatter rather than shift) is compared with ``max(abs_px, rel x median |F_geometry|)``, in pixels of a
``reference_width``-wide frame. A pair above the threshold cuts the clip between i and i + 1; the pieces with at least
two frames are announced as clips ``"<id>/s<k>"``, so pairs are never drawn across a drifted frame (a drifted frame k
breaks both (k-1, k) and (k, k+1) and drops out). A pair with too few valid pixels is not judged and kept.
The guard costs one teacher call per consecutive pair and T depth renders (no gradients) per clip.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import torch

from v2g import Cameras, DISTeacher, FlowTeacher, geometry_induced_flow
from v2g._checks import split_depth_result
from v2g.errors import ConfigError
from v2g.regularizer import RenderDepthFn

__all__ = ["DriftReport", "PoseDriftGuard"]

_CHUNK = 8


@dataclass
class DriftReport:
    """The guard's verdict on one consecutive pair of a clip.

    Attributes:
        clip_id: the clip as captured.
        pair: (i, i + 1).
        offset_px: norm of the median flow difference, reference pixels.
        flow_px: median geometric flow magnitude, reference pixels.
        valid_fraction: fraction of pixels used.
        judged: False when too few pixels were valid to judge (the pair is kept).
        drifted: the pair was cut.
    """

    clip_id: str
    pair: tuple[int, int]
    offset_px: float
    flow_px: float
    valid_fraction: float
    judged: bool
    drifted: bool


class PoseDriftGuard:
    """Skips frame pairs with pose drift by splitting clips (see the module docstring).

    Args:
        teacher: flow estimator for the check (default :class:`v2g.DISTeacher`; pass the regularizer's).
        abs_px: offsets below this (reference pixels) always pass.
        rel: offsets below ``rel x`` the median geometric flow pass (depth errors scale the flow, drift shifts it).
        reference_width: width in which the thresholds are expressed (the core's 720-pixel reference).
        min_valid_fraction: pairs with fewer valid pixels are not judged.
        min_alpha: source pixels below this rendered alpha are not used.

    Attributes:
        reports: the :class:`DriftReport` list of the last clip checked.
    """

    def __init__(
        self,
        teacher: FlowTeacher | None = None,
        *,
        abs_px: float = 3.0,
        rel: float = 0.5,
        reference_width: float = 720.0,
        min_valid_fraction: float = 0.05,
        min_alpha: float = 0.5,
    ) -> None:
        for name, value in (("abs_px", abs_px), ("rel", rel), ("reference_width", reference_width)):
            if not value > 0:
                raise ConfigError(
                    f"PoseDriftGuard: expected {name} > 0, got {value!r}.", expected="> 0", actual=value
                )
        if not 0.0 <= min_valid_fraction <= 1.0:
            raise ConfigError(
                f"PoseDriftGuard: expected min_valid_fraction in [0, 1], got {min_valid_fraction!r}."
            )
        self.teacher: FlowTeacher = teacher if teacher is not None else DISTeacher()
        self.abs_px, self.rel, self.reference_width = float(abs_px), float(rel), float(reference_width)
        self.min_valid_fraction, self.min_alpha = float(min_valid_fraction), float(min_alpha)
        self.reports: list[DriftReport] = []

    @torch.no_grad()
    def assess(
        self, frames: torch.Tensor, cameras: Cameras, render_depth: RenderDepthFn, clip_id: str = "clip"
    ) -> list[DriftReport]:
        """Judges every consecutive pair of one clip.

        Args:
            frames: (T, 3, H, W) restored frames in [0, 1].
            cameras: T cameras at H x W.
            render_depth: the host's depth source ``fn(cameras, requires_grad) -> depth or (depth, alpha)``.
            clip_id: copied into the reports.
        """
        count, _, height, width = frames.shape
        if len(cameras) != count or (cameras.height, cameras.width) != (height, width):
            raise ConfigError(
                f"PoseDriftGuard.assess: {count} frames of {height}x{width} but {len(cameras)} cameras "
                f"at {cameras.height}x{cameras.width}."
            )
        scale = self.reference_width / width
        depths, alphas = [], []
        for i in range(count):
            depth, alpha = split_depth_result(
                "PoseDriftGuard.assess", "render_depth", render_depth(cameras[i], False), allow_none=False
            )
            depths.append(depth.detach().float())
            alphas.append(None if alpha is None else alpha.detach().float())
        flows = []
        for start in range(0, count - 1, _CHUNK):
            idx = list(range(start, min(start + _CHUNK, count - 1)))
            a = frames[idx].float()
            b = frames[[i + 1 for i in idx]].float()
            flows.append(self.teacher(a, b).detach().float())
        teacher_flow = torch.cat(flows) if flows else frames.new_zeros(0, 2, height, width)
        reports = []
        for i in range(count - 1):
            device = depths[i].device
            src = cameras[i].to(device=device, dtype=torch.float32)
            dst = cameras[i + 1].to(device=device, dtype=torch.float32)
            geo, valid = geometry_induced_flow(depths[i], src, dst, depths[i + 1])
            tflow = teacher_flow[i : i + 1].to(geo.device)
            valid = valid & torch.isfinite(tflow).all(dim=1, keepdim=True)
            alpha = alphas[i]
            if alpha is not None:
                valid = valid & (alpha >= self.min_alpha)
            fraction = float(valid.float().mean())
            if fraction < self.min_valid_fraction or int(valid.sum()) < 8:
                reports.append(DriftReport(clip_id, (i, i + 1), 0.0, 0.0, fraction, False, False))
                continue
            mask = valid[0, 0]
            diff = (tflow - geo)[0][:, mask]
            offset = float(torch.linalg.vector_norm(diff.median(dim=1).values)) * scale
            magnitude = float(torch.linalg.vector_norm(geo[0][:, mask], dim=0).median()) * scale
            drifted = offset > max(self.abs_px, self.rel * magnitude)
            reports.append(DriftReport(clip_id, (i, i + 1), offset, magnitude, fraction, True, drifted))
        self.reports = reports
        return reports

    def split(
        self, frames: torch.Tensor, cameras: Cameras, clip_id: str, *, render_depth: RenderDepthFn
    ) -> list[tuple[torch.Tensor, Cameras, str]]:
        """The clip's pieces between drifted pairs, as (frames, cameras, clip id); the whole clip when none drifted."""
        reports = self.assess(frames, cameras, render_depth, clip_id)
        cuts = [r.pair[1] for r in reports if r.drifted]
        if not cuts:
            return [(frames, cameras, clip_id)]
        bounds = [0, *cuts, frames.shape[0]]
        pieces = []
        for k, (start, end) in enumerate(itertools.pairwise(bounds)):
            if end - start >= 2:
                pieces.append((frames[start:end], cameras[list(range(start, end))], f"{clip_id}/s{k}"))
        return pieces
