from __future__ import annotations

import numpy as np
import pytest
import torch

import v2g


def test_dis_on_middlebury_motorcycle():
    skimage_data = pytest.importorskip("skimage.data")
    left, right, disparity = skimage_data.stereo_motorcycle()
    to_t = lambda im: torch.from_numpy(np.ascontiguousarray(im)).permute(2, 0, 1)[None].float() / 255.0
    flow = v2g.DISTeacher()(to_t(left), to_t(right))[0].numpy()
    valid = np.isfinite(disparity)
    # ground-truth flow left -> right is (-disparity, 0); invalid disparities are +inf
    epe = np.sqrt((flow[0] + disparity) ** 2 + flow[1] ** 2)[valid]
    assert epe.mean() <= 3.0
    assert np.abs(flow[0][valid] + disparity[valid]).mean() < np.abs(disparity[valid]).mean() / 5


def test_dis_recovers_a_synthetic_shift():
    g = torch.Generator().manual_seed(0)
    base = torch.nn.functional.interpolate(
        torch.rand(1, 3, 24, 32, generator=g), size=(96, 128), mode="bicubic"
    )
    shifted = torch.roll(base, shifts=(0, 3), dims=(2, 3))
    flow = v2g.DISTeacher(num_threads=1)(base.clamp(0, 1), shifted.clamp(0, 1))
    interior = flow[0, :, 16:-16, 16:-16]
    assert interior[0].median().item() == pytest.approx(3.0, abs=0.3)
    assert interior[1].abs().median().item() < 0.3


def test_dis_finest_scale_known_levels():
    from v2g.teacher import dis_finest_scale

    assert dis_finest_scale("medium", 720) == 1  # the paper's clips keep OpenCV's MEDIUM level
    assert dis_finest_scale("medium", 512) == 1
    assert dis_finest_scale("medium", 511) == 0
    assert dis_finest_scale("medium", 128) == 0
    assert dis_finest_scale("ultrafast", 1024) == 2
    assert dis_finest_scale("fast", 1023) == 1
    assert dis_finest_scale("fast", 300) == 0
    assert dis_finest_scale("medium", 720, min_finest_width=400) == 0


def test_dis_patch_known_sizes():
    from v2g.teacher import dis_patch

    assert dis_patch("medium", 720) == (8, 3)  # the paper's clips: OpenCV's MEDIUM patches
    assert dis_patch("medium", 256) == (8, 3)  # full resolution, already min_finest_width wide
    assert dis_patch("medium", 300) == (8, 3)
    assert dis_patch("medium", 128) == (4, 1)  # half the width: half the patch, the preset's overlap
    assert dis_patch("medium", 192) == (6, 2)
    assert dis_patch("medium", 64) == (4, 1)  # never below 4 px
    assert dis_patch("ultrafast", 128) == (4, 2)
    assert dis_patch("medium", 720, min_finest_width=1000) == (5, 1)  # level 0 at 720 < 1000


def test_dis_describe_names_the_rule():
    assert v2g.DISTeacher().describe() == {
        "teacher": "dis",
        "preset": "medium",
        "min_finest_width": 256,
        "rule": 2,
    }
    assert v2g.DISTeacher("fast", min_finest_width=None).describe()["min_finest_width"] is None


def _smooth_flow_pair(seed: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A 128 x 96 texture and its warp by a smooth, non-uniform flow (2..3.5 px in x, +-1 px in y)."""
    g = torch.Generator().manual_seed(seed)
    H, W = 96, 128
    a = torch.nn.functional.interpolate(torch.rand(1, 3, 48, 64, generator=g), size=(H, W), mode="bicubic")
    a = a.clamp(0, 1)
    ys, xs = torch.meshgrid(torch.arange(H).double(), torch.arange(W).double(), indexing="ij")
    fx, fy = 2.0 + 1.5 * torch.sin(2 * np.pi * xs / W), torch.cos(2 * np.pi * ys / H)
    # b(q) = a(q - f(q)): for a smooth f the forward flow of a at p is f(p) up to second order
    grid = torch.stack([(xs - fx + 0.5) / W * 2 - 1, (ys - fy + 0.5) / H * 2 - 1], -1)[None].float()
    b = torch.nn.functional.grid_sample(a, grid, mode="bicubic", padding_mode="border", align_corners=False)
    return a, b.clamp(0, 1), torch.stack([fx, fy])


@pytest.mark.parametrize("seed", [0, 1])
def test_dis_resolution_adaption_helps_small_frames(seed):
    a, b, gt = _smooth_flow_pair(seed)
    err = {}
    for mfw in (256, None):
        flow = v2g.DISTeacher(min_finest_width=mfw, num_threads=1)(a, b)[0].double()
        err[mfw] = (flow - gt).norm(dim=0)[12:-12, 12:-12].mean().item()
    assert err[256] < 0.15
    assert err[256] < 0.7 * err[None]


def test_dis_keeps_the_opencv_preset_at_720px():
    import cv2  # a core dependency: no skip

    g = torch.Generator().manual_seed(3)
    a = torch.nn.functional.interpolate(
        torch.rand(1, 3, 60, 90, generator=g), size=(480, 720), mode="bicubic"
    )
    b = torch.roll(a, shifts=(1, 2), dims=(2, 3))
    a, b = a.clamp(0, 1), b.clamp(0, 1)
    ours = v2g.DISTeacher(num_threads=1)(a, b)[0].permute(1, 2, 0).numpy()
    from v2g.teacher import _to_gray_u8

    ga, gb = _to_gray_u8(a)[0], _to_gray_u8(b)[0]
    theirs = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM).calc(ga, gb, None)
    np.testing.assert_array_equal(ours, theirs)


def test_dis_errors():
    with pytest.raises(v2g.ConfigError, match="unknown preset"):
        v2g.DISTeacher("slow")
    with pytest.raises(v2g.ConfigError, match="min_finest_width"):
        v2g.DISTeacher(min_finest_width=0)
    with pytest.raises(v2g.ShapeError, match="DISTeacher: expected images_a and images_b of the same shape"):
        v2g.DISTeacher()(torch.zeros(1, 3, 8, 8), torch.zeros(1, 3, 8, 9))


class _TinyFlowNet(torch.nn.Module):
    """RAFT-like call convention: forward(image1, image2, iters=...) -> list of flows at full resolution."""

    def __init__(self, stride: int = 8) -> None:
        super().__init__()
        self.stride = stride
        self.conv = torch.nn.Conv2d(6, 2, 3, padding=1)
        self.seen: list[tuple[int, ...]] = []

    def forward(self, image1, image2, iters: int = 2):
        if image1.shape[-1] % self.stride or image1.shape[-2] % self.stride:
            raise ValueError("input not padded")
        self.seen.append(tuple(image1.shape))
        self.last_range = (float(image1.min()), float(image1.max()))
        out = self.conv(torch.cat([image1, image2], dim=1))
        return [out * 0.5 for _ in range(iters - 1)] + [out]


class _CatConv(torch.nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.conv = torch.nn.Conv2d(6, 2, 3, padding=1)

    def forward(self, image1, image2):
        return self.conv(torch.cat([image1, image2], dim=1))


class TestTorchFlowTeacher:
    def test_pads_to_the_stride_and_unpads(self):
        net = _TinyFlowNet()
        teacher = v2g.TorchFlowTeacher(net, stride=8, call_kwargs={"iters": 3})
        a, b = torch.rand(2, 3, 13, 21), torch.rand(2, 3, 13, 21)
        flow = teacher(a, b)
        assert flow.shape == (2, 2, 13, 21) and net.seen[-1] == (2, 3, 16, 24)
        # un-padded output equals the centre crop of the model's padded output (RAFT's InputPadder layout)
        pads = (1, 2, 1, 2)
        x = [torch.nn.functional.pad(i * 2 - 1, pads, mode="replicate") for i in (a, b)]
        with torch.no_grad():
            full = net(x[0], x[1], iters=3)[-1]
        assert torch.allclose(flow, full[:, :, 1:14, 1:22], atol=1e-6)

    def test_normalisation(self):
        net = _TinyFlowNet(stride=1)
        v2g.TorchFlowTeacher(net, stride=1)(torch.zeros(1, 3, 4, 4), torch.ones(1, 3, 4, 4))
        assert net.last_range == (-1.0, -1.0)
        v2g.TorchFlowTeacher(net, stride=1, normalization="zero_255")(
            torch.ones(1, 3, 4, 4), torch.ones(1, 3, 4, 4)
        )
        assert net.last_range == pytest.approx((255.0, 255.0))
        v2g.TorchFlowTeacher(net, stride=1, normalization=lambda x: x + 7)(
            torch.zeros(1, 3, 4, 4), torch.zeros(1, 3, 4, 4)
        )
        assert net.last_range == (7.0, 7.0)

    def test_frozen_and_no_grad(self):
        net = _TinyFlowNet(stride=1)
        teacher = v2g.TorchFlowTeacher(net, stride=1)
        a = torch.rand(1, 3, 4, 4, requires_grad=True)
        flow = teacher(a, a)
        assert (
            not flow.requires_grad and not any(p.requires_grad for p in net.parameters()) and not net.training
        )

    def test_checkpoint_round_trip(self, tmp_path):
        net = _TinyFlowNet()
        path = tmp_path / "tiny.pth"
        torch.save({"model": {f"module.{k}": v for k, v in net.state_dict().items()}}, path)
        loaded = v2g.TorchFlowTeacher.from_checkpoint(path, _TinyFlowNet, state_dict_key="model")
        a, b = torch.rand(1, 3, 16, 16), torch.rand(1, 3, 16, 16)
        assert torch.allclose(loaded(a, b), v2g.TorchFlowTeacher(net)(a, b))
        exported = tmp_path / "tiny.pt2"
        torch.export.save(torch.export.export(_CatConv().eval(), (a, b)), str(exported))
        assert v2g.TorchFlowTeacher.from_checkpoint(exported)(a, b).shape == (1, 2, 16, 16)

    def test_errors(self, tmp_path):
        with pytest.raises(v2g.MissingWeightsError, match="never downloads"):
            v2g.TorchFlowTeacher.from_checkpoint(tmp_path / "missing.pth", _TinyFlowNet)
        bad = tmp_path / "bad.pth"
        torch.save({"x": torch.zeros(1)}, bad)
        with pytest.raises(v2g.ConfigError, match="torch.export"):
            v2g.TorchFlowTeacher.from_checkpoint(bad)
        with pytest.raises(v2g.ConfigError, match="key 'model' not in"):
            v2g.TorchFlowTeacher.from_checkpoint(bad, _TinyFlowNet, state_dict_key="model")
        with pytest.raises(v2g.ConfigError, match="nn.Module"):
            v2g.TorchFlowTeacher(lambda a, b: a)
        with pytest.raises(v2g.ConfigError, match="unknown normalization"):
            v2g.TorchFlowTeacher(_TinyFlowNet(), normalization="bgr")
        with pytest.raises(v2g.ConfigError, match="stride >= 1"):
            v2g.TorchFlowTeacher(_TinyFlowNet(), stride=0)

        class _Low(torch.nn.Module):
            def forward(self, a, b):
                return torch.zeros(a.shape[0], 2, a.shape[2] // 8, a.shape[3] // 8)

        with pytest.raises(v2g.ShapeError, match="full resolution"):
            v2g.TorchFlowTeacher(_Low())(torch.zeros(1, 3, 16, 16), torch.zeros(1, 3, 16, 16))

        class _Weird(torch.nn.Module):
            def forward(self, a, b):
                return {"other": 1}

        with pytest.raises(v2g.ShapeError, match="cannot find the flow"):
            v2g.TorchFlowTeacher(_Weird())(torch.zeros(1, 3, 16, 16), torch.zeros(1, 3, 16, 16))

    def test_dict_outputs(self):
        class _DictNet(torch.nn.Module):
            def forward(self, a, b):
                return {"flow_preds": [a[:, :2] * 0, a[:, :2] * 0 + 1]}

        flow = v2g.TorchFlowTeacher(_DictNet(), stride=1)(torch.zeros(1, 3, 4, 4), torch.zeros(1, 3, 4, 4))
        assert torch.equal(flow, torch.ones(1, 2, 4, 4))


def test_protocol():
    assert isinstance(v2g.DISTeacher(), v2g.FlowTeacher)
    assert isinstance(v2g.TorchFlowTeacher(_TinyFlowNet()), v2g.FlowTeacher)
