"""The maps of one V2G pair after training, for the report's teacher flow / student flow / V2G mask figure.

The pair is frames 0 -> 1 of the last round's first clip (the restored frames the regularizer was given). The teacher
flow is recomputed with :class:`v2g.DISTeacher` (the pipeline's teacher) both ways, its validity and confidence with
:func:`v2g.teacher_reliability` at the regularizer's settings; the student flow is the final model's
geometry-induced flow from its rendered depth (occlusions masked with the rendered target depth). The mask is what
V2G weights a pixel by: teacher confidence x teacher validity x student validity x (alpha >= ``min_alpha``).
"""

from __future__ import annotations

from typing import Any

import torch

import v2g

__all__ = ["pair_maps"]


@torch.no_grad()
def pair_maps(run: Any) -> dict[str, Any]:
    """``{"teacher", "student": (2, H, W) px, "mask": (H, W), "source", "target": (3, H, W), "clip": id}`` of a
    :class:`~..loop.corefine.CoRefinement` after training; ``{}`` without V2G or pseudo-views."""
    reg, pseudo = run.reg, run.pseudo
    if reg is None or not pseudo.clip_ids or len(pseudo.frames(pseudo.clip_ids[0])) < 2:
        return {}
    cfg = reg.config
    clip = pseudo.clip_ids[0]
    frames = pseudo.frames(clip)[:2].float().cpu()
    h, w = frames.shape[-2:]
    teacher = v2g.DISTeacher()
    fw, bw = teacher(frames[:1], frames[1:]).float(), teacher(frames[1:], frames[:1]).float()
    scale = cfg.flow_scale(w)
    valid_t, conf = v2g.teacher_reliability(
        fw,
        bw,
        max_flow=cfg.max_flow_px / scale,
        cycle_ratio=cfg.cycle_ratio,
        min_confidence=cfg.min_confidence,
        cycle_sigma_ratio=cfg.cycle_sigma_ratio,
        magnitude_sigma=cfg.magnitude_sigma_px / scale,
    )
    K, w2c = pseudo.cameras(clip).K[:2].float(), pseudo.cameras(clip).w2c[:2].float()
    r = run.trainer.render_chunked(K, w2c, w, h)
    depth, alpha = r.depth.float().cpu(), r.alpha.float().cpu()
    cams = v2g.Cameras(K.cpu(), w2c.cpu(), h, w)
    student, valid_s = v2g.geometry_induced_flow(depth[:1], cams[[0]], cams[[1]], depth_dst=depth[1:])
    mask = conf * valid_t * valid_s * (alpha[:1] >= cfg.min_alpha)
    return {
        "teacher": fw[0],
        "student": student[0],
        "mask": mask[0, 0].float(),
        "source": frames[0],
        "target": frames[1],
        "clip": clip,
    }
