"""``V2GRegularizer.step`` inside a trainer: several pairs per step, host syncs, skips that must be explicit."""

from __future__ import annotations

import pytest
import torch

import v2g
from tests.core.conftest import ExactTeacher, indexed_frames, look_cameras

_READS = {
    torch.Tensor.item,
    torch.Tensor.tolist,
    torch.Tensor.__bool__,
    torch.Tensor.__float__,
    torch.Tensor.__int__,
    torch.Tensor.__index__,
    torch.Tensor.cpu,
    torch.Tensor.numpy,
}


class Tracked(torch.Tensor):
    """A tensor whose device-to-host reads are counted; every result computed from it is Tracked too, so the count
    covers everything derived from the rendered depth and the base loss (what lives on the GPU in a real step)."""

    reads: list[str] = []

    @classmethod
    def __torch_function__(cls, func, types, args=(), kwargs=None):
        if func in _READS:
            Tracked.reads.append(func.__name__)
        return super().__torch_function__(func, types, args, kwargs or {})


def _reg(n: int = 5, *, paper: bool = True, **config) -> v2g.V2GRegularizer:
    cams = look_cameras(n, dtype=torch.float32)
    # the paper's numbers without trust gates (both directions drawn), or the default configuration
    cfg = (
        v2g.V2GConfig.paper(reference_width=None, bidirectional=True, **config)
        if paper
        else v2g.V2GConfig(reference_width=None, **config)
    )
    reg = v2g.V2GRegularizer(cfg, teacher=ExactTeacher(cams, 3.0))
    reg.add_clip(indexed_frames(n), cams, clip_id="c")
    return reg


def _render(value: float = 2.5, tracked: bool = False):
    def render(cameras, requires_grad):
        depth = torch.full((len(cameras), 1, 12, 16), value)
        return (depth.as_subclass(Tracked) if tracked else depth).requires_grad_(requires_grad)

    return render


class TestSeveralPairs:
    def test_one_cap_and_one_warmup_tick_for_k_pairs(self):
        reg = _reg(lambda_v2g=10.0, warmup_updates=4)
        out = reg.step(render_depth=_render(1.5), base_loss=0.01, num_pairs=3)
        assert out.info["num_pairs"] == 3 and len(out.info["pairs"]) == 3
        assert reg.valid_updates == 1 and out.info["weight"] == pytest.approx(10.0 / 4)
        assert out.info["capped"] and out.loss.item() == pytest.approx(
            0.9 * 0.01, rel=1e-5
        )  # one cap, not three

    def test_pooled_loss_equals_the_reference_over_the_batch(self):
        reg = _reg(warmup_updates=0)
        pairs = reg.sample_pairs(3)
        depth = 1.0 + torch.rand(
            3, 1, 12, 16, generator=torch.Generator().manual_seed(1), dtype=torch.float64
        )
        out = reg.loss_from_depths(pairs, depth.clone().requires_grad_())
        cams = reg._clips["c"].cameras
        src, dst = cams[[p.src for p in pairs]], cams[[p.dst for p in pairs]]
        student, valid_g = v2g.geometry_induced_flow(depth, src, dst)
        teacher = ExactTeacher(cams, 3.0)
        target = torch.cat([teacher(indexed_frames(5)[[p.src]], indexed_frames(5)[[p.dst]]) for p in pairs])
        from v2g.cache import weight_table

        records = [reg._clips["c"].records[(p.src, p.dst)] for p in pairs]
        conf_w = torch.stack([weight_table(1.5, dtype=torch.float64)[r.code.long()] for r in records])
        teacher_flow = torch.stack([r.flow.double() for r in records])
        expected = v2g.v2g_loss(student, teacher_flow, conf_w * valid_g)
        assert out.info["raw_loss"] == pytest.approx(float(expected), rel=1e-6)
        assert torch.allclose(teacher_flow, target.double(), atol=2e-2)  # fp16 cache of the exact teacher

    def test_batched_render_gets_all_cameras_in_one_call(self):
        reg = _reg()
        calls = []

        def render(cameras, requires_grad):
            calls.append(len(cameras))
            return torch.full((len(cameras), 1, 12, 16), 2.5, requires_grad=requires_grad)

        out = reg.step(render_depth=render, base_loss=1.0, num_pairs=4, batched_render=True)
        assert calls == [4, 4] and out.info["skipped"] is None
        unbatched = _reg()
        ref = unbatched.step(render_depth=_render(2.5), base_loss=1.0, num_pairs=4)
        assert ref.info["pairs"] == out.info["pairs"] and ref.loss.item() == pytest.approx(out.loss.item())


class TestSyncs:
    @pytest.mark.parametrize("paper", [True, False])
    def test_one_read_per_step_and_none_with_sync_false(self, paper):
        reg = _reg(paper=paper)  # the default configuration's trust gates included
        base = torch.tensor(1.0).as_subclass(Tracked)
        for k in (1, 3):
            Tracked.reads.clear()
            out = reg.step(render_depth=_render(tracked=True), base_loss=base, num_pairs=k)
            assert Tracked.reads == ["tolist"] and out.info["skipped"] is None
            Tracked.reads.clear()
            out = reg.step(render_depth=_render(tracked=True), base_loss=base, num_pairs=k, sync=False)
            out.loss.backward()
            assert Tracked.reads == []
            assert out.info["skipped"] is None and Tracked.reads == ["tolist"]
        assert reg.valid_updates == 4  # counters advanced on the device, info read late or not at all

    def test_after_step_hook_still_gets_every_record(self):
        pm = v2g.get_plugin_manager(autoload=False)
        seen = []

        class Log:
            @v2g.hookimpl
            def v2g_after_step(self, info):
                seen.append(info["valid_updates"])

        pm.register(Log())
        reg = _reg()
        reg.plugin_manager = pm
        for _ in range(3):
            reg.step(render_depth=_render(), base_loss=1.0, sync=False)
        assert seen == [1, 2, 3]


class TestExplicitSkips:
    def test_nan_base_loss_skips_with_one_warning(self):
        reg = _reg()
        with pytest.warns(RuntimeWarning, match="base_loss is nan"):
            out = reg.step(render_depth=_render(), base_loss=float("nan"))
        assert out.info["skipped"].startswith("non-finite base loss") and reg.valid_updates == 0
        assert out.loss.item() == 0.0

    @pytest.mark.parametrize("base", [0.0, -1.0])
    def test_non_positive_base_loss_is_not_a_valid_update(self, base):
        reg = _reg()
        out = reg.step(render_depth=_render(), base_loss=torch.tensor(base))
        assert out.info["skipped"].startswith("base loss <= 0") and reg.valid_updates == 0
        assert out.loss.item() == 0.0

    def test_source_depth_without_grad_is_reported_not_counted_and_said_once(self):
        reg = _reg()
        no_grad = lambda c, g: torch.full((1, 1, 12, 16), 2.5)
        with pytest.warns(RuntimeWarning, match="does not require grad") as record:
            first = reg.step(render_depth=no_grad, base_loss=1.0)
            reg.step(render_depth=no_grad, base_loss=1.0)
        assert len([w for w in record if "require grad" in str(w.message)]) == 1
        assert (
            first.info["skipped"].startswith("depth_src does not require grad") and first.info["raw_loss"] > 0
        )
        assert reg.valid_updates == 0

    def test_alpha_of_the_wrong_shape_is_a_clear_error(self):
        reg = _reg()
        pair = reg.sample_pair()
        depth = torch.full((1, 1, 12, 16), 2.5, requires_grad=True)
        with pytest.raises(v2g.ShapeError, match=r"alpha_src of shape \(1, 1, 12, 16\)"):
            reg.loss_from_depths(pair, depth, alpha_src=torch.ones(1, 12, 16, 1))
        with pytest.raises(v2g.ShapeError, match=r"depth_src of shape \(2, 1, 12, 16\)"):
            reg.loss_from_depths(reg.sample_pairs(2), depth)


class TestSteering:
    def test_source_picks_a_pair_starting_at_that_frame(self):
        reg = _reg(6)
        for t in range(6):
            pair = reg.sample_pair(source=("c", t))
            assert (pair.clip_id, pair.src) == ("c", t)
        out = reg.step(render_depth=_render(), base_loss=1.0, source=("c", 4))
        assert out.info["pair"][:2] == ("c", 4)

    def test_unknown_source_falls_back_to_the_uniform_draw(self):
        reg = _reg()
        assert reg.sample_pair(source=("other", 0)).clip_id == "c"

    def test_source_draw_matches_the_plugin_it_replaces(self):
        class PairAt:
            want = ("c", 2)

            @v2g.hookimpl
            def v2g_select_pair(self, candidates, generator, step):
                matches = [c for c in candidates if (c[0], c[1]) == self.want]
                return matches[int(torch.randint(len(matches), (1,), generator=generator))]

        pm = v2g.get_plugin_manager(autoload=False)
        pm.register(PairAt())
        by_plugin, by_arg = _reg(), _reg()
        by_plugin.plugin_manager = pm
        for _ in range(10):
            a, b = by_plugin.sample_pair(), by_arg.sample_pair(source=("c", 2))
            assert (a.src, a.dst) == (b.src, b.dst)
