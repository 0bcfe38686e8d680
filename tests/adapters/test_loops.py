"""Miniature host loops on the CPU renderer: installing an adapter adds V2G through the hooks and reduces depth error,
the manual patch does exactly what install() does, and uninstalling restores the host bit for bit."""

from __future__ import annotations

import math
from typing import Any

import pytest
import torch

import v2g

from . import loops
from .hosts import genfusion_like as gl
from .hosts import gsfixer_like as gx
from .hosts import guidedvd_like as gv
from .hosts import scene as sc

HOSTS = ("genfusion", "gsfixer", "guidedvd")
# the host attributes the adapters wrap, as they are before any test runs
ORIGINALS = {
    "gl.render": vars(gl)["render"],
    "gl.add_trainset": vars(gl.OutpaintBase)["add_trainset"],
    "gl.clear": vars(gl.RegSet)["clear"],
    "gl.train": vars(gl.TrainManager)["train"],
    "gx.render": vars(gx)["render"],
    "gx.add_trainset": vars(gx.OutpaintBase)["add_trainset"],
    "gv.render": vars(gv)["render"],
    "gv.training": vars(gv)["training"],
    "gv.preprocess": vars(gv.ViewCrafterWrapper)["preprocess_video_diffusion"],
    "gv.diffusion": vars(gv.ViewCrafterWrapper)["run_video_diffusion"],
    "Tensor.backward": vars(torch.Tensor)["backward"],
}


class Recorder:
    """A plugin that logs the host's lifecycle announcements."""

    def __init__(self) -> None:
        self.clips: list[tuple[str, torch.Tensor, v2g.Cameras]] = []
        self.resets = 0
        self.base_losses: list[float] = []

    @v2g.hookimpl
    def v2g_clip_restored(self, frames: torch.Tensor, cameras: v2g.Cameras, clip_id: str) -> None:
        self.clips.append((clip_id, frames.clone(), cameras))

    @v2g.hookimpl
    def v2g_pseudo_views_reset(self) -> None:
        self.resets += 1

    @v2g.hookimpl
    def v2g_before_backward(self, base_loss: torch.Tensor) -> None:
        assert not base_loss.requires_grad
        self.base_losses.append(float(base_loss))


def run_host(host: str, mode: str, **kwargs: Any) -> loops.Run:
    if host == "guidedvd":
        return loops.guidedvd(mode, **kwargs)
    return loops.genfusion_family(host, mode, iterations=24 if host == "genfusion" else 18, **kwargs)


@pytest.fixture(scope="module", params=HOSTS)
def runs(request: pytest.FixtureRequest) -> dict[str, Any]:
    host = request.param
    recorder = Recorder()
    out: dict[str, Any] = {"host": host, "recorder": recorder}
    out["off"] = run_host(host, "off")
    out["install"] = run_host(host, "install", plugins=(recorder,))
    out["manual"] = run_host(host, "manual")
    out["off_again"] = run_host(host, "off")
    return out


def backward_calls(run: loops.Run) -> int:
    return run.counts["backward"] if run.counts is not None else run.host.backward_calls


def test_v2g_reduces_depth_error(runs: dict[str, Any]) -> None:
    off, on = runs["off"], runs["install"]
    assert on.regularizer.valid_updates > 10
    assert on.depth_error() < 0.9 * off.depth_error(), (runs["host"], on.depth_error(), off.depth_error())


def host_start(host: str) -> int:
    """The miniature hosts' own pseudo-view start (GenFusion/GSFixer start_diffusion_iter, guidedvd
    start_sample_pseudo)."""
    return loops.GUIDEDVD_START if host == "guidedvd" else 6


def test_one_v2g_step_per_backward_from_the_host_start(runs: dict[str, Any]) -> None:
    """install() counts the host's iterations and reads its pseudo-view start from the host's arguments: one V2G step
    per backward() after that start, none before."""
    on, rec, host = runs["install"], runs["recorder"], runs["host"]
    calls = backward_calls(on)
    assert calls == backward_calls(runs["off"])  # the host still calls backward once per step
    assert on.adapter.active_start == host_start(host) and on.adapter.iteration == calls
    assert on.regularizer.steps == len(rec.base_losses) == calls - host_start(host)
    assert all(math.isfinite(b) and b > 0 for b in rec.base_losses)


def test_manual_patch_equals_install_bitwise(runs: dict[str, Any]) -> None:
    for a, b in zip(runs["install"].params(), runs["manual"].params()):
        assert torch.equal(a, b)
    assert runs["manual"].regularizer.clip_ids == runs["install"].regularizer.clip_ids


def test_uninstall_restores_host_exactly(runs: dict[str, Any]) -> None:
    for a, b in zip(runs["off"].params(), runs["off_again"].params()):
        assert torch.equal(a, b)
    assert any(not torch.equal(a, b) for a, b in zip(runs["off"].params(), runs["install"].params()))
    now = {
        "gl.render": vars(gl)["render"],
        "gl.add_trainset": vars(gl.OutpaintBase)["add_trainset"],
        "gl.clear": vars(gl.RegSet)["clear"],
        "gl.train": vars(gl.TrainManager)["train"],
        "gx.render": vars(gx)["render"],
        "gx.add_trainset": vars(gx.OutpaintBase)["add_trainset"],
        "gv.render": vars(gv)["render"],
        "gv.training": vars(gv)["training"],
        "gv.preprocess": vars(gv.ViewCrafterWrapper)["preprocess_video_diffusion"],
        "gv.diffusion": vars(gv.ViewCrafterWrapper)["run_video_diffusion"],
        "Tensor.backward": vars(torch.Tensor)["backward"],
    }
    assert all(now[k] is ORIGINALS[k] for k in ORIGINALS)
    assert "train" not in vars(
        gx.TrainManager
    )  # the inherited method was wrapped on the subclass and removed again
    assert not runs["install"].adapter.installed


def test_capture_in_frame_order_with_cameras(runs: dict[str, Any]) -> None:
    host, rec, run = runs["host"], runs["recorder"], runs["install"]
    ids = [c[0] for c in rec.clips]
    assert len(ids) == len(set(ids))
    assert rec.resets == run.adapter.round
    if host == "genfusion":
        # 3 rounds x 2 overlapping 16-frame clips (poses 0-15, 12-27), whole clips, at the camera size
        assert ids == [f"r{r}/c{k}" for r in (1, 2, 3) for k in (0, 1)] and rec.resets == 3
        path = gl.OutpaintSparse(None, None, run.host.args).poses(1)
        _clip_id, frames, cams = rec.clips[3]
        assert frames.shape == (16, 3, loops.H, loops.W)
        torch.testing.assert_close(cams.w2c, path.w2c[12:28])
        torch.testing.assert_close(cams.K, path.K[12:28])
        assert cams.K[0, 0, 2].item() == pytest.approx(loops.W / 2 + loops.CX_SHIFT)
    elif host == "gsfixer":
        assert ids == ["r1/c0", "r2/c0"]
        _, frames, cams = rec.clips[0]
        assert frames.shape == (49, 3, loops.H, loops.W)  # restored below the cameras' full resolution
        full_K = run.host.scene.train_items[0]["cam_info"].K
        full_h, full_w = loops.GSFIXER_CAMERA_SIZE
        scale = torch.tensor([[loops.W / full_w], [loops.H / full_h], [1.0]], dtype=torch.float64)
        torch.testing.assert_close(cams.K[7], torch.tensor(full_K) * scale)
        torch.testing.assert_close(cams.w2c[15], cams.w2c[16])
        torch.testing.assert_close(cams.w2c[32], cams.w2c[33])
        torch.testing.assert_close(cams.w2c[0], torch.tensor(run.host.scene.train_items[0]["cam_info"].w2c))
        stats = run.regularizer.clip_stats("r2/c0")
        directions = 2 if loops.V2G_CONFIG.bidirectional else 1
        assert stats["zero_baseline_pairs"] == 2 and stats["pairs"] == directions * (48 + 47 - 2)
        assert run.adapter.clip_meta["r2/c0"] == {"reference_frames": (0, 48)}
    else:
        assert ids == ["r1/c0", "r2/c0", "r3/c0"]
        _, frames, cams = rec.clips[1]
        assert frames.shape == (
            25,
            3,
            loops.H,
            loops.W,
        )  # resized to the training size, as the host's pseudo-views
        _truth, train, _ = loops.world(centred=True)
        # which_train_view is an int (second restoration: view 1); c2ws came back as numpy float32
        torch.testing.assert_close(cams.w2c[0], train.w2c[1], atol=1e-5, rtol=0)
        torch.testing.assert_close(cams.K[0], train.K[0], atol=1e-9, rtol=0)  # centred K, the view's FoV
        assert run.adapter.clip_meta["r3/c0"] == {"train_view_frame": 0}


def test_captured_frames_are_the_restored_frames(runs: dict[str, Any]) -> None:
    """The frames announced are exactly the host's restored frames (the oracle teacher recognises every one)."""
    for _, frames, _ in runs["recorder"].clips:
        assert all(sc._key(f) in runs["install"].teacher.table for f in frames)
