"""Pose-drift guard: pairs whose teacher flow is shifted against the geometry-induced flow are cut out of the clip."""

from __future__ import annotations

import math

import pytest
import torch
from v2g.adapters.base import V2GAdapterWarning
from v2g.adapters.drift import PoseDriftGuard
from v2g.adapters.genfusion import GenFusionAdapter

import v2g
from v2g.errors import ConfigError, ShapeError

from . import loops
from .hosts import scene as sc

T, DRIFTED = 9, 4


def drifted(cams: v2g.Cameras, index: int, angle: float) -> v2g.Cameras:
    """The same cameras with frame ``index`` turned by ``angle`` about y (the pose the host believes)."""
    w2c = cams.w2c.clone()
    c, s = math.cos(angle), math.sin(angle)
    rot = torch.tensor([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1]], dtype=w2c.dtype)
    w2c[index] = rot @ w2c[index]
    return v2g.Cameras(cams.K, w2c, cams.height, cams.width)


@pytest.fixture(scope="module")
def clip() -> dict[str, object]:
    truth = sc.textured_room()
    true_cams = sc.look_cameras(
        torch.linspace(-0.4, 0.4, T).tolist(), loops.H, loops.W, cx_shift=loops.CX_SHIFT
    )
    rgb, depth, _ = sc.render_truth(truth, true_cams)
    teacher = sc.OracleTeacher()
    teacher.register(rgb, true_cams, depth)  # the video follows the true trajectory
    model = sc.GaussianModel(sc.perturb_depth(truth, torch.zeros(3), 0.25, seed=2))  # imperfect geometry
    render_depth = GenFusionAdapter().depth_source(sc.render_2dgs, model, None, torch.zeros(3))
    return {"frames": rgb, "cams": true_cams, "teacher": teacher, "render_depth": render_depth}


def test_flags_only_the_pairs_of_the_drifted_frame(clip) -> None:
    guard = PoseDriftGuard(clip["teacher"])
    reports = guard.assess(clip["frames"], drifted(clip["cams"], DRIFTED, 0.04), clip["render_depth"], "c")
    assert [r.pair for r in reports if r.drifted] == [(DRIFTED - 1, DRIFTED), (DRIFTED, DRIFTED + 1)]
    assert all(r.judged for r in reports) and guard.reports == reports
    kept = [r for r in reports if not r.drifted]
    assert max(r.offset_px for r in kept) < 0.5 * min(r.offset_px for r in reports if r.drifted)


def test_split_drops_the_drifted_frame(clip) -> None:
    guard = PoseDriftGuard(clip["teacher"])
    pieces = guard.split(
        clip["frames"], drifted(clip["cams"], DRIFTED, 0.04), "c", render_depth=clip["render_depth"]
    )
    assert [p[2] for p in pieces] == ["c/s0", "c/s2"]
    assert [p[0].shape[0] for p in pieces] == [DRIFTED, T - DRIFTED - 1]
    torch.testing.assert_close(pieces[1][1].w2c, clip["cams"].w2c[DRIFTED + 1 :])
    assert torch.equal(pieces[1][0], clip["frames"][DRIFTED + 1 :])


def test_wrong_geometry_alone_is_not_drift(clip) -> None:
    """The model's depth is off by up to 25 % per Gaussian: the flow differs locally but is not shifted."""
    guard = PoseDriftGuard(clip["teacher"])
    pieces = guard.split(clip["frames"], clip["cams"], "c", render_depth=clip["render_depth"])
    assert len(pieces) == 1 and pieces[0][2] == "c" and pieces[0][0] is clip["frames"]
    assert all(r.judged and not r.drifted for r in guard.reports)


def test_pairs_without_valid_depth_are_kept(clip) -> None:
    guard = PoseDriftGuard(clip["teacher"])
    empty = lambda cams, grad: torch.zeros(1, 1, cams.height, cams.width)
    reports = guard.assess(clip["frames"], drifted(clip["cams"], DRIFTED, 0.04), empty)
    assert not any(r.judged or r.drifted for r in reports)


def test_adapter_announces_the_pieces(clip) -> None:
    reg = v2g.V2GRegularizer(loops.V2G_CONFIG, teacher=clip["teacher"])
    adapter = GenFusionAdapter(reg, drift_guard=PoseDriftGuard(clip["teacher"]))
    cams = drifted(clip["cams"], DRIFTED, 0.04)
    with pytest.warns(V2GAdapterWarning, match="no depth source is known yet"):
        assert adapter.clip_restored(clip["frames"], cams) == ["r0/c0"]
    adapter.pseudo_views_reset()
    adapter.render_depth = clip["render_depth"]
    assert adapter.clip_restored(clip["frames"], cams) == ["r1/c0/s0", "r1/c0/s2"]
    assert reg.clip_ids == ["r1/c0/s0", "r1/c0/s2"]


def test_errors(clip) -> None:
    with pytest.raises(ConfigError, match="expected abs_px > 0"):
        PoseDriftGuard(clip["teacher"], abs_px=0.0)
    with pytest.raises(ConfigError, match=r"min_valid_fraction in \[0, 1\]"):
        PoseDriftGuard(clip["teacher"], min_valid_fraction=2.0)
    guard = PoseDriftGuard(clip["teacher"])
    with pytest.raises(ConfigError, match="9 frames of 24x32 but 8 cameras"):
        guard.assess(clip["frames"], clip["cams"][list(range(8))], clip["render_depth"])
    with pytest.raises(
        ShapeError, match="PoseDriftGuard.assess: render_depth must return depth or .* got str"
    ):
        guard.assess(clip["frames"], clip["cams"], lambda cams, grad: "depth")
    with pytest.raises(ShapeError, match=r"must return depth or \(depth, alpha\), got no depth \(None\)"):
        guard.assess(clip["frames"], clip["cams"], lambda cams, grad: None)
