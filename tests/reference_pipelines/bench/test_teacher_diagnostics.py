"""The bench's flow diagnostics against ground truth, on a hand-made clip with known flows."""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

import pytest
import torch
from v2g.reference_pipelines.bench.runner import teacher_diagnostics

import v2g

H, W = 24, 32


def _clip(frames: int = 3) -> dict[str, Any]:
    """A fronto-parallel plane at depth 4 seen by cameras sliding sideways (1 px of flow per frame: f = 8,
    baseline 0.5 m), so the true flow is a uniform -1 px in x away from the image's right border."""
    K = torch.tensor([[8.0, 0, W / 2], [0, 8.0, H / 2], [0, 0, 1]])
    w2c = torch.eye(4).repeat(frames, 1, 1)
    w2c[:, 0, 3] = -0.5 * torch.arange(frames, dtype=torch.float32)
    cams = v2g.Cameras(K.expand(frames, 3, 3), w2c, H, W)
    return {
        "cameras": cams,
        "frames": torch.rand(frames, 3, H, W, generator=torch.Generator().manual_seed(0)),
        "depth": torch.full((frames, 1, H, W), 4.0),
        "true_depth": True,
    }


class _Trainer:
    """Renders the plane at a fixed (possibly wrong) depth."""

    def __init__(self, depth: float) -> None:
        self.depth = depth

    def render_chunked(self, K: torch.Tensor, w2c: torch.Tensor, width: int, height: int) -> Any:
        n = len(w2c)
        return SimpleNamespace(
            depth=torch.full((n, 1, height, width), self.depth), alpha=torch.ones(n, 1, height, width)
        )


class _ConstantTeacher:
    """Flow a -> b is ``shift`` px in x for a later frame b, ``-shift`` for an earlier one (told apart by content:
    the test passes consecutive frames, so the call's order is what matters)."""

    def __init__(self, clip: dict[str, Any], shift: float) -> None:
        self.first = clip["frames"][0]
        self.shift = shift

    def __call__(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        flow = torch.zeros(len(a), 2, H, W)
        forward = torch.equal(a[0], self.first)  # (frames[:-1], frames[1:]) starts with frame 0
        flow[:, 0] = self.shift if forward else -self.shift
        return flow


def test_known_flows_and_confident_split() -> None:
    clip = _clip()
    restorer = SimpleNamespace(clips={"r0c0": clip})
    # the truth is -1 px; the teacher says -1.5 px (error 0.5), the geometry at depth 2 says -2 px (error 1)
    out = teacher_diagnostics(restorer, _Trainer(2.0), teacher=_ConstantTeacher(clip, -1.5))
    assert out["pairs"] == 2
    assert out["gt_flow_mean"] == pytest.approx(1.0, abs=1e-4)
    assert out["teacher_epe"] == pytest.approx(0.5, abs=1e-4)
    assert out["student_epe"] == pytest.approx(1.0, abs=1e-4)
    # a constant +-1.5 px pair is cycle consistent: confident wherever the forward warp stays inside
    assert 0.9 < out["confident_fraction"] <= 1.0
    assert out["confident_teacher_epe"] == pytest.approx(0.5, abs=1e-4)
    assert out["confident_student_epe"] == pytest.approx(1.0, abs=1e-4)
    assert out["confident_teacher_better"] == pytest.approx(1.0)
    assert math.isnan(out["teacher_rule"])  # a teacher without describe(): no rule to compare
    # the geometry at the true depth beats the teacher everywhere
    exact = teacher_diagnostics(restorer, _Trainer(4.0), teacher=_ConstantTeacher(clip, -1.5))
    assert exact["confident_student_epe"] == pytest.approx(0.0, abs=1e-4)
    assert exact["confident_teacher_better"] == pytest.approx(0.0)


def _sliding_clip(frames: int = 3) -> dict[str, Any]:
    """The plane clip with frames that really move: frame k is a smooth texture shifted by k px to the left."""
    clip = _clip(frames)
    texture = torch.nn.functional.interpolate(
        torch.rand(1, 3, 8, 12, generator=torch.Generator().manual_seed(1)), size=(H, W + 8), mode="bicubic"
    ).clamp(0, 1)
    clip["frames"] = torch.cat([texture[..., k : k + W] for k in range(frames)])
    return clip


def test_gates_keep_where_the_teacher_explains_the_frames_better() -> None:
    clip = _sliding_clip()
    restorer = SimpleNamespace(clips={"r0c0": clip})
    # the truth is -1 px: a teacher at -1.0 px explains the frames, the geometry at depth 2 (-2 px) does not
    out = teacher_diagnostics(restorer, _Trainer(2.0), teacher=_ConstantTeacher(clip, -1.0))
    assert out["teacher_epe"] == pytest.approx(0.0, abs=1e-4)
    assert out["kept_fraction"] > 0.5  # the edge band is empty (a plane); arbitration keeps most pixels
    assert out["kept_teacher_better"] == pytest.approx(1.0)
    # the geometry at the true depth explains them as well as the teacher: agreement never counts as trust
    exact = teacher_diagnostics(restorer, _Trainer(4.0), teacher=_ConstantTeacher(clip, -1.0))
    # ... except next to the first column, whose geometry flow is undefined (it leaves the image) but whose
    # landing still enters the geometry's 3 x 3 residual box: at most the one column beside it (1 of 31)
    assert exact["kept_fraction"] <= 1 / 31
    assert exact["kept_teacher_better"] == 0.0 or math.isnan(exact["kept_teacher_better"])
    # without the gates every confident pixel is kept
    open_gates = v2g.V2GConfig(arbitration_margin=None, edge_rtol=None)
    ungated = teacher_diagnostics(
        restorer, _Trainer(2.0), teacher=_ConstantTeacher(clip, -1.0), config=open_gates
    )
    assert ungated["kept_fraction"] == pytest.approx(1.0)


def test_inconsistent_teacher_is_never_confident() -> None:
    clip = _clip()
    restorer = SimpleNamespace(clips={"r0c0": clip})

    class Inconsistent(_ConstantTeacher):
        def __call__(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
            flow = torch.zeros(len(a), 2, H, W)
            flow[:, 1] = 6.0  # both directions +6 px in y: cycle error 12 px > 0.08 x 24
            return flow

    out = teacher_diagnostics(restorer, _Trainer(2.0), teacher=Inconsistent(clip, 0.0))
    assert out["confident_fraction"] == 0.0
    assert math.isnan(out["confident_teacher_epe"]) and math.isnan(out["confident_teacher_better"])
    assert out["teacher_epe"] > 5.0  # the unrestricted error still counts every pixel


def test_reliability_kwargs_follow_the_reference_width() -> None:
    cfg = v2g.V2GConfig()
    at_ref = cfg.reliability_kwargs(720)
    assert at_ref["max_flow"] == pytest.approx(cfg.max_flow_px)
    assert at_ref["magnitude_sigma"] == pytest.approx(cfg.magnitude_sigma_px)
    assert cfg.reliability_kwargs(180)["max_flow"] == pytest.approx(cfg.max_flow_px / 4)
    assert at_ref["cycle_ratio"] == cfg.cycle_ratio and at_ref["min_confidence"] == cfg.min_confidence


def test_gate_kwargs_name_the_config_fields() -> None:
    cfg = v2g.V2GConfig(
        arbitration_margin=0.02,
        arbitration_window=5,
        arbitration_relative_margin=0.25,
        edge_rtol=None,
        edge_radius=2,
    )
    assert cfg.gate_kwargs() == {
        "arbitration_margin": 0.02,
        "arbitration_window": 5,
        "arbitration_relative_margin": 0.25,
        "edge_rtol": None,
        "edge_radius": 2,
    }
