from __future__ import annotations

import io

import pytest
import torch

import v2g
from tests.core.conftest import ExactTeacher as _ExactTeacher
from tests.core.conftest import indexed_frames as _indexed_frames
from tests.core.conftest import look_cameras


def _core_config(**kwargs) -> v2g.V2GConfig:
    """The paper's loss without the trust gates (tested in test_trust.py): these tests check the loss itself."""
    return v2g.V2GConfig(arbitration_margin=None, edge_rtol=None, reliability_weight=False, **kwargs)


def _make(n: int = 5, *, config: v2g.V2GConfig | None = None, depth: float = 3.0):
    cams = look_cameras(n, dtype=torch.float32)
    frames = _indexed_frames(n)
    reg = v2g.V2GRegularizer(config or _core_config(reference_width=None), teacher=_ExactTeacher(cams, depth))
    reg.add_clip(frames, cams, clip_id="c0")
    return reg, cams


class TestV2GRegularizer:
    def test_pairs_are_inside_one_clip_with_stride_one_or_two(self):
        reg, cams = _make(5)
        reg.add_clip(_indexed_frames(3), cams[:3], clip_id="c1")
        assert reg.num_pairs == 2 * (4 + 3) + 2 * (2 + 1)
        seen = set()
        for _ in range(200):
            pair = reg.sample_pair()
            assert pair.stride in (1, 2)
            seen.add((pair.clip_id, pair.src, pair.dst))
        assert {c for c, _, _ in seen} == {"c0", "c1"} and all(max(i, j) < 3 for c, i, j in seen if c == "c1")

    def test_true_depth_gives_near_zero_loss_and_wrong_depth_a_gradient_towards_it(self):
        reg, cams = _make(4, config=_core_config(reference_width=None, warmup_updates=0))
        pair = reg.sample_pair()
        good = reg.loss_from_depths(pair, torch.full((1, 1, 12, 16), 3.0), torch.full((1, 1, 12, 16), 3.0))
        assert good.info["raw_loss"] < 1e-6 and good.info["valid_fraction"] > 0.5
        depth = torch.full((1, 1, 12, 16), 2.0, requires_grad=True)
        out = reg.loss_from_depths(pair, depth)
        out.loss.backward()
        assert out.info["raw_loss"] > 1e-3
        assert (depth.grad[depth.grad != 0] < 0).all()  # increasing the too-small depth lowers the loss

    def test_step_renders_source_with_grad_and_target_without(self):
        reg, _ = _make(4)
        calls = []

        def render(cameras, requires_grad):
            calls.append((requires_grad, torch.is_grad_enabled()))
            return torch.full((1, 1, 12, 16), 2.5, requires_grad=requires_grad), torch.ones(1, 1, 12, 16)

        out = reg.step(render_depth=render, base_loss=torch.tensor(1.0))
        assert calls == [(True, True), (False, False)] and out.info["skipped"] is None
        assert out.loss.requires_grad

    def test_warmup_counts_valid_updates_only(self):
        reg, _ = _make(4)
        empty = torch.zeros(1, 1, 12, 16)
        out = reg.step(render_depth=lambda c, g: empty, base_loss=1.0)
        assert (
            out.info["skipped"].startswith("no valid pixel")
            and reg.valid_updates == 0
            and out.loss.item() == 0
        )
        good = lambda c, g: torch.full((1, 1, 12, 16), 2.0, requires_grad=g)
        weights = [reg.step(render_depth=good, base_loss=100.0).info["weight"] for _ in range(3)]
        assert weights == pytest.approx([0.014 / 100, 0.014 * 2 / 100, 0.014 * 3 / 100])

    def test_cap_binds_and_is_reported(self):
        reg, _ = _make(4, config=_core_config(reference_width=None, warmup_updates=0, lambda_v2g=10.0))
        depth = torch.full((1, 1, 12, 16), 1.0, requires_grad=True)
        out = reg.step(render_depth=lambda c, g: depth, base_loss=torch.tensor(0.01))
        assert out.info["capped"] and out.loss.item() == pytest.approx(0.9 * 0.01, rel=1e-5)
        assert out.info["share"] == pytest.approx(0.9) and out.info["cap_bind_rate"] == 1.0
        out.loss.backward()
        assert depth.grad.abs().sum() > 0

    def test_resolution_normalisation(self):
        base = _core_config(reference_width=None, warmup_updates=0)
        ref = _core_config(reference_width=32.0, warmup_updates=0)  # frames are 16 wide: flows x 2
        raws = []
        for cfg in (base, ref):
            reg, _ = _make(3, config=cfg)
            pair = reg.sample_pair()
            raws.append(reg.loss_from_depths(pair, torch.full((1, 1, 12, 16), 1.5)).info["raw_loss"])
        assert raws[1] > raws[0] * 1.5  # Smooth-L1 grows between 2x (L1 range) and 4x (quadratic range)
        assert raws[1] < raws[0] * 4.0 + 1e-6
        assert ref.flow_scale(16) == 2.0 and v2g.V2GConfig().flow_scale(720) == 1.0

    def test_nonfinite_depth_is_masked_and_counted(self):
        reg, _ = _make(3)
        depth = torch.full((1, 1, 12, 16), 2.0)
        depth[..., :3, :] = float("nan")
        depth.requires_grad_()
        out = reg.step(render_depth=lambda c, g: depth, base_loss=1.0)
        assert out.info["nonfinite_depth"] == 3 * 16 and torch.isfinite(out.loss)
        out.loss.backward()
        assert torch.isfinite(depth.grad).all()

    def test_nonfinite_teacher_values_are_invalid_and_counted(self):
        cams = look_cameras(3, dtype=torch.float32)
        exact = _ExactTeacher(cams, 3.0)

        def broken(a, b):
            flow = exact(a, b)
            flow[:, :, 0, :4] = float("nan")
            return flow

        reg = v2g.V2GRegularizer(_core_config(reference_width=None), teacher=broken)
        reg.add_clip(_indexed_frames(3), cams, clip_id="n")
        assert reg.clip_stats("n")["nonfinite_teacher"] == 2 * 4 * 2 * reg.num_pairs // 2
        out = reg.step(
            render_depth=lambda c, g: torch.full((1, 1, 12, 16), 3.0, requires_grad=g), base_loss=1.0
        )
        assert (
            out.info["skipped"] is None
            and out.info["nonfinite_teacher"] > 0
            and out.info["raw_loss"] < 1e-4
            and torch.isfinite(out.loss)
        )

    def test_zero_baseline_pairs_are_skipped(self):
        cams = look_cameras(3, dtype=torch.float32)
        same = v2g.Cameras(cams.K, torch.stack([cams.w2c[0], cams.w2c[0], cams.w2c[1]]), 12, 16)
        reg = v2g.V2GRegularizer(teacher=_ExactTeacher(same, 3.0))
        reg.add_clip(_indexed_frames(3), same, clip_id="z")
        pairs = {(p.src, p.dst) for p in (reg.sample_pair() for _ in range(100))}
        assert (0, 1) not in pairs and (1, 0) not in pairs and reg.clip_stats("z")["zero_baseline_pairs"] == 1

    def test_clear_and_no_clips(self):
        reg, _ = _make(3)
        reg.clear()
        out = reg.step(render_depth=lambda c, g: torch.ones(1, 1, 12, 16))
        assert out.info["skipped"] == "no clips" and out.loss.item() == 0.0 and reg.num_pairs == 0

    def test_teacher_cache_is_compact_and_on_cpu(self):
        reg, _ = _make(5)
        per_pair = reg.cache_nbytes() / reg.num_pairs
        assert per_pair == 12 * 16 * 5
        h, w = 480, 720  # the paper's clips: fp16 flow + uint8 code must stay under 2 MB per directed pair
        record = v2g.TeacherRecord.pack(
            torch.randn(2, h, w), torch.ones(1, h, w, dtype=torch.bool), torch.rand(1, h, w)
        )
        assert record.nbytes < 2e6 and record.flow.device.type == "cpu"

    def test_confidence_codes_round_trip(self):
        from v2g.cache import encode_confidence, weight_table

        conf = torch.rand(1000, dtype=torch.float64)
        valid = conf > 0.3
        code = encode_confidence(valid, conf)
        decoded = weight_table(1.0, dtype=torch.float64)[code.long()]
        assert torch.equal(decoded == 0, ~valid)
        assert (decoded[valid] - conf[valid]).abs().max() <= 0.5 / 254 + 1e-12
        assert torch.allclose(weight_table(1.5, dtype=torch.float64)[code.long()], decoded**1.5)

    def test_state_round_trip_gives_identical_next_steps(self):
        reg, _ = _make(5)
        depth = lambda c, g: torch.full((1, 1, 12, 16), 2.2, requires_grad=g)
        for _ in range(7):
            reg.step(render_depth=depth, base_loss=1.0)
        buffer = io.BytesIO()
        torch.save(reg.state_dict(), buffer)
        buffer.seek(0)
        restored = v2g.V2GRegularizer(reg.config, teacher=_ExactTeacher(look_cameras(5), 3.0))
        restored.load_state_dict(torch.load(buffer, weights_only=True))
        for _ in range(5):
            a = reg.step(render_depth=depth, base_loss=1.0)
            b = restored.step(render_depth=depth, base_loss=1.0)
            assert a.info["pair"] == b.info["pair"] and a.info["weight"] == b.info["weight"] > 0
            assert a.loss.item() == b.loss.item() > 0

    def test_load_state_rejects_other_config(self):
        reg, _ = _make(3)
        other = v2g.V2GRegularizer(v2g.V2GConfig(lambda_v2g=0.5), teacher=reg.teacher)
        with pytest.raises(v2g.ConfigError, match="another V2GConfig"):
            other.load_state_dict(reg.state_dict())
        with pytest.raises(v2g.ConfigError, match="unsupported state version"):
            reg.load_state_dict({"version": 99})

    def test_add_clip_errors(self):
        reg, cams = _make(3)
        with pytest.raises(v2g.ShapeError, match="3 frames but 2 cameras"):
            reg.add_clip(_indexed_frames(3), cams[:2])
        with pytest.raises(v2g.ShapeError, match="cameras.resize"):
            reg.add_clip(
                _indexed_frames(3, 6, 8), cams
            )  # larger frames are the restorer's resolution, smaller not
        with pytest.raises(v2g.ConfigError, match="v2g.Cameras"):
            reg.add_clip(_indexed_frames(3), cams.K)
        with pytest.raises(v2g.ShapeError, match=r"\(1, 1, 12, 16\)"):
            reg.loss_from_depths(reg.sample_pair(), torch.ones(1, 1, 6, 8))
        with pytest.raises(v2g.ShapeError, match="render_depth returned None"):
            reg.step(render_depth=lambda c, g: None)
        with pytest.raises(v2g.ConfigError, match="no plugin implements"):
            reg.step()
        with pytest.raises(v2g.ConfigError, match="V2GConfig"):
            v2g.V2GRegularizer(config={"lambda_v2g": 1})

    def test_no_valid_pixel_names_the_cause(self):
        cams = look_cameras(3, dtype=torch.float32)
        reg = v2g.V2GRegularizer(teacher=_ExactTeacher(cams, 3.0))
        reg.add_clip(_indexed_frames(3), cams)

        def reason(value):
            out = reg.step(render_depth=lambda c, g: torch.full((1, 1, 12, 16), value, requires_grad=g))
            assert reg.valid_updates == 0 and out.loss.item() == 0.0
            return out.info["skipped"]

        assert "depth_src is negative" in reason(-3.0) and "OpenGL" in reason(-3.0)
        assert "no finite positive value" in reason(0.0) and "world-to-camera" in reason(0.0)
        # poses that put every point behind the target camera: the message blames the poses, not the depth
        behind = v2g.Cameras(cams.K[:2], torch.stack([torch.eye(4), torch.eye(4)]), 12, 16)
        behind.w2c[1, 2, 3] = -10.0
        reg = v2g.V2GRegularizer(teacher=_ExactTeacher(behind, 3.0))
        reg.add_clip(_indexed_frames(2), behind)
        out = reg.step(render_depth=lambda c, g: torch.full((1, 1, 12, 16), 2.0, requires_grad=g))
        assert (
            "world-to-camera in OpenCV axes" in out.info["skipped"] and "inverse depth" in out.info["skipped"]
        )


class TestConfig:
    def test_defaults_are_the_papers(self):
        cfg = v2g.V2GConfig()
        assert (cfg.lambda_v2g, cfg.warmup_updates, cfg.cap_ratio, cfg.gamma, cfg.beta, cfg.eps) == (
            0.014,
            100,
            0.9,
            1.5,
            1.0,
            1e-6,
        )
        assert (cfg.max_flow_px, cfg.cycle_ratio, cfg.min_confidence, cfg.strides, cfg.reference_width) == (
            96.0,
            0.08,
            0.4,
            (1, 2),
            720.0,
        )
        assert v2g.V2GConfig.from_dict(cfg.to_dict()) == cfg

    @pytest.mark.parametrize(
        ("kwargs", "match"),
        [
            ({"cap_ratio": 0}, "cap_ratio > 0"),
            ({"lambda_v2g": -1}, "lambda_v2g >= 0"),
            ({"warmup_updates": 1.5}, "warmup_updates"),
            ({"min_confidence": 2}, "min_confidence"),
            ({"strides": ()}, "strides"),
            ({"reference_width": 0}, "reference_width"),
        ],
    )
    def test_bad_values(self, kwargs, match):
        with pytest.raises(v2g.ConfigError, match=match):
            v2g.V2GConfig(**kwargs)
        with pytest.raises(v2g.ConfigError, match="unknown keys"):
            v2g.V2GConfig.from_dict({"lamda": 1})


class TestRestoredFramesInAddClip:
    @pytest.mark.parametrize(
        ("frames", "error", "match"),
        [
            ((_indexed_frames(3) * 255).to(torch.uint8), v2g.ShapeError, r"uint8.*divide by 255"),
            (_indexed_frames(3) * 255, v2g.InputError, r"frame 0 .*0\.\.255: divide by 255"),
            (_indexed_frames(1), v2g.ShapeError, r"1 frame\(s\), need at least 2"),
            (torch.full((3, 3, 12, 16), float("nan")), v2g.InputError, r"frame 0 contains NaN"),
        ],
    )
    def test_bad_frames_are_refused_with_the_fix(self, frames, error, match):
        cams = look_cameras(len(frames), dtype=torch.float32)
        reg = v2g.V2GRegularizer(teacher=_ExactTeacher(cams, 3.0))
        with pytest.raises(error, match=r"V2GRegularizer.add_clip: restored frames.*" + match):
            reg.add_clip(frames, cams)
        assert reg.num_pairs == 0
