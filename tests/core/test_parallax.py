"""The teacher's parallax (v2g.parallax) and the infinity rule of the regularizer (V2GConfig.infinity_parallax_px)."""

from __future__ import annotations

import warnings

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import v2g
from v2g.parallax import teacher_parallax

from .conftest import frame_index, indexed_frames, look_cameras

H, W = 24, 32


def _pairs(cams: v2g.Cameras, src: int, dsts: list[int]) -> tuple[torch.Tensor, torch.Tensor]:
    rays, offsets = zip(*(v2g.pair_rays(cams[[src]], cams[[j]]) for j in dsts))
    return torch.cat(rays), torch.cat(offsets)


def _flows(depth: torch.Tensor, cams: v2g.Cameras, src: int, dsts: list[int]) -> torch.Tensor:
    return torch.cat([v2g.geometry_induced_flow(depth, cams[[src]], cams[[j]])[0] for j in dsts])


def _inside(depth: torch.Tensor, cams: v2g.Cameras, src: int, dsts: list[int]) -> torch.Tensor:
    """(K, 1, H, W) float: the landing at ``depth`` and the landing at infinity both fall inside the target."""
    far = torch.full_like(depth, 1e12)
    return torch.cat(
        [
            v2g.geometry_induced_flow(depth, cams[[src]], cams[[j]])[1]
            & v2g.geometry_induced_flow(far, cams[[src]], cams[[j]])[1]
            for j in dsts
        ]
    ).double()


def test_exact_landings_give_the_rms_parallax_against_infinity():
    """With the true landings, P is the weighted RMS over the pairs of the distance between the landing at the
    true depth and the landing at infinity (both from geometry_induced_flow, an independent path)."""
    cams = look_cameras(4, H, W, step=0.2, yaw=0.05)
    g = torch.Generator().manual_seed(0)
    depth = 1.0 + 4.0 * torch.rand(1, 1, H, W, generator=g, dtype=torch.float64)
    dsts = [0, 2, 3]
    weight = (0.2 + 0.8 * torch.rand(3, 1, H, W, generator=g, dtype=torch.float64)) * _inside(
        depth, cams, 1, dsts
    )
    rays, offset = _pairs(cams, 1, dsts)
    grid = v2g.pixel_grid(H, W, dtype=torch.float64)
    p = teacher_parallax(grid + _flows(depth, cams, 1, dsts), rays, offset, weight)
    far = _flows(torch.full_like(depth, 1e12), cams, 1, dsts)
    gap = (_flows(depth, cams, 1, dsts) - far).norm(dim=1, keepdim=True)
    mass = weight.sum(0, keepdim=True)
    expected = ((weight * gap**2).sum(0, keepdim=True) / mass.clamp_min(1e-300)).sqrt()
    seen = mass > 0
    assert p.shape == (1, 1, H, W) and float(seen.double().mean()) > 0.8
    assert torch.allclose(p[seen], expected[seen], rtol=1e-9, atol=1e-9)
    assert float(p[seen].min()) > 0 and torch.equal(p[~seen], torch.zeros_like(p[~seen]))


def test_infinity_is_zero_past_infinity_negative_and_rotation_says_nothing():
    cams = look_cameras(3, H, W, step=0.2, yaw=0.05)
    grid = v2g.pixel_grid(H, W, dtype=torch.float64)
    rays, offset = _pairs(cams, 0, [1, 2])
    weight = _inside(torch.full((1, 1, H, W), 2.0, dtype=torch.float64), cams, 0, [1, 2])
    at_inf = _flows(torch.full((1, 1, H, W), 1e12, dtype=torch.float64), cams, 0, [1, 2])
    near = _flows(torch.full((1, 1, H, W), 2.0, dtype=torch.float64), cams, 0, [1, 2])
    assert float(teacher_parallax(grid + at_inf, rays, offset, weight).abs().max()) < 1e-6
    beyond = teacher_parallax(grid + at_inf - (near - at_inf), rays, offset, weight)  # mirrored past infinity
    assert float(beyond[weight.sum(0, keepdim=True) > 0].max()) < 0
    # a pure rotation (same centre): the landing does not depend on depth, so the parallax is 0 (uninformative)
    rot = v2g.Cameras(cams.K[:2], cams.w2c[:2].clone(), H, W)
    rot.w2c[1, :3, 3] = rot.w2c[1, :3, :3] @ (rot.w2c[0, :3, :3].T @ rot.w2c[0, :3, 3])
    r_rays, r_off = _pairs(rot, 0, [1])
    flow = _flows(torch.full((1, 1, H, W), 2.0, dtype=torch.float64), rot, 0, [1])
    assert float(r_off.abs().max()) < 1e-12
    assert torch.equal(
        teacher_parallax(grid + flow, r_rays, r_off, torch.ones_like(weight[:1])),
        torch.zeros(1, 1, H, W, dtype=torch.float64),
    )
    # no weight at a pixel: 0 there
    none = teacher_parallax(grid + near, rays, offset, torch.zeros_like(weight))
    assert torch.equal(none, torch.zeros_like(none))


@settings(max_examples=25, deadline=None)
@given(scale=st.floats(0.01, 100.0), seed=st.integers(0, 2**16), noise=st.floats(0.0, 2.0))
def test_parallax_ignores_the_weights_scale(scale: float, seed: int, noise: float):
    """Only the weights' ratios matter: scaling them all leaves P unchanged, even for noisy landings."""
    cams = look_cameras(4, 8, 10, step=0.2, yaw=0.05)
    g = torch.Generator().manual_seed(seed)
    depth = 1.0 + 4.0 * torch.rand(1, 1, 8, 10, generator=g, dtype=torch.float64)
    landing = v2g.pixel_grid(8, 10, dtype=torch.float64) + _flows(depth, cams, 2, [0, 1, 3])
    landing = landing + noise * torch.randn(landing.shape, generator=g, dtype=torch.float64)
    weight = torch.rand(3, 1, 8, 10, generator=g, dtype=torch.float64)
    rays, offset = _pairs(cams, 2, [0, 1, 3])
    a = teacher_parallax(landing, rays, offset, weight)
    b = teacher_parallax(landing, rays, offset, weight * scale)
    assert torch.allclose(a, b, rtol=1e-9, atol=1e-9)


class _DepthMapTeacher:
    """The true flow of a scene with a per-pixel depth map (at any size of the frames it is given)."""

    def __init__(self, cameras: v2g.Cameras, depth: torch.Tensor) -> None:
        self.cameras, self.depth = cameras, depth

    def __call__(self, images_a: torch.Tensor, images_b: torch.Tensor) -> torch.Tensor:
        h, w = images_a.shape[-2:]
        cams = (
            self.cameras.resize(h, w) if (h, w) != (self.cameras.height, self.cameras.width) else self.cameras
        )
        depth = torch.nn.functional.interpolate(self.depth, size=(h, w), mode="nearest")
        flows = []
        for a, b in zip(images_a, images_b):
            i, j = frame_index(a), frame_index(b)
            flows.append(v2g.geometry_induced_flow(depth, cams[[i]], cams[[j]])[0].float())
        return torch.cat(flows)


def _sky_scene(n: int = 5) -> tuple[v2g.Cameras, torch.Tensor]:
    cams = look_cameras(n, H, W, step=0.3, yaw=0.0)
    depth = torch.full((1, 1, H, W), 2.0, dtype=torch.float64)
    depth[..., : H // 2, :] = 1e9  # the upper half is sky
    return cams, depth


def _sky_regularizer(rule: float | None, **overrides: object) -> v2g.V2GRegularizer:
    cams, depth = _sky_scene()
    cfg = v2g.V2GConfig(reference_width=None, warmup_updates=0, infinity_parallax_px=rule, **overrides)
    reg = v2g.V2GRegularizer(cfg, teacher=_DepthMapTeacher(cams, depth))
    reg.add_clip(indexed_frames(5, H, W), cams, clip_id="c")
    return reg


def test_the_infinity_rule_marks_the_sky_and_leaves_the_teacher_cache_alone():
    on, off = _sky_regularizer(0.5, infinity_radius=2), _sky_regularizer(None)
    far = on._clips["c"].far
    assert off._clips["c"].far is None and off.clip_stats("c")["far_fraction"] is None
    assert far is not None and far.shape == (5, 1, H, W) and far.dtype == torch.bool
    assert bool(far[:, :, : H // 2].all())  # the sky, in every frame
    # the ground at 2 m is not, except the band of infinity_radius rows next to the sky
    r = on.config.infinity_radius
    assert r == 2 and bool(far[:, :, H // 2 : H // 2 + r].all())
    assert float(far[:, :, H // 2 + r :].double().mean()) < 0.1
    assert 0.5 + r / H <= on.clip_stats("c")["far_fraction"] < 0.65
    for key, record in off._clips["c"].records.items():  # the mask is applied at step time, not in the cache
        assert torch.equal(on._clips["c"].records[key].code, record.code)


def test_the_sky_leaves_the_loss_and_no_other_pixel_gains_weight():
    """The rule removes the sky's pixels from the loss but not from R's base mass: each ground pixel's gradient is
    the same with and without it (cap not binding), the sky's is zero, and R falls with the sky's share."""
    cams, depth = _sky_scene()
    wrong = depth.float() * 1.3
    wrong[..., : H // 2, :] = 2.5  # the Gaussians that paint the sky sit at finite depth
    grads, infos = {}, {}
    for rule in (0.5, None):
        reg = _sky_regularizer(rule, arbitration_margin=None, edge_rtol=None, infinity_radius=2)
        seen: list[torch.Tensor] = []

        def render(c: v2g.Cameras, grad: bool) -> torch.Tensor:
            d = wrong.expand(len(c), 1, H, W).clone().requires_grad_(grad)
            if grad:
                seen.append(d)
            return d

        out = reg.step(render_depth=render)
        out.loss.backward()
        grads[rule], infos[rule] = seen[0].grad[0, 0], out.info
    assert infos[0.5]["pair"] == infos[None]["pair"]
    assert infos[None]["infinity_coverage"] is None
    assert 0.3 < infos[0.5]["infinity_coverage"] < 0.7
    # R counts mass (the sky's flow is short, its confidence high), the coverage pixels: R falls at least as much
    assert infos[0.5]["reliability"] <= infos[None]["reliability"] * (1 - infos[0.5]["infinity_coverage"])
    band = H // 2 + 2  # the sky and the dilation band next to it
    ground, sky = grads[0.5][band:], grads[0.5][:band]
    assert float(grads[None][:band].abs().sum()) > 0 and float(sky.abs().sum()) == 0.0
    assert float(grads[None][band:].abs().sum()) > 0
    assert torch.allclose(ground, grads[None][band:], rtol=1e-5, atol=1e-12)


def test_the_infinity_rule_reads_pixels_of_the_teachers_frames():
    """The tolerance is in pixels of the frames the teacher saw: 1.5 x a plane's parallax marks the plane from a
    teacher at the render size, and nothing from one at twice the size (there it is 0.75 x on the render grid)."""
    cams = look_cameras(3, H, W, step=0.3, yaw=0.0)
    plane = torch.full((1, 1, H, W), 1.0, dtype=torch.float64)
    grid = v2g.pixel_grid(H, W, dtype=torch.float64)
    rays, offset = _pairs(cams, 1, [0, 2])
    weight = _inside(plane, cams, 1, [0, 2])
    p = teacher_parallax(grid + _flows(plane, cams, 1, [0, 2]), rays, offset, weight)
    seen = weight.sum(0, keepdim=True) > 0
    parallax = float(p[seen].max())
    assert float(p[seen].min()) > 0.9 * parallax  # one plane, one baseline: one parallax
    cfg = v2g.V2GConfig(reference_width=None, infinity_parallax_px=1.5 * parallax, infinity_radius=0)
    fine = torch.nn.functional.interpolate(indexed_frames(3, H, W), scale_factor=2, mode="nearest")
    marked = {}
    for name, frames in (("render", indexed_frames(3, H, W)), ("2x", fine)):
        reg = v2g.V2GRegularizer(cfg, teacher=_DepthMapTeacher(cams, plane))
        reg.add_clip(frames, cams, clip_id="c")
        valid = reg._clips["c"].records[(1, 0)].code > 0
        marked[name] = float(reg._clips["c"].far[1][valid].double().mean())
    # 2x: only the column where the area-averaged flow mixes landings inside and outside the image (a shorter flow)
    assert marked["render"] == 1.0 and marked["2x"] < 1.5 / W


def test_the_rule_survives_a_checkpoint():
    reg = _sky_regularizer(0.5)
    cams, depth = _sky_scene()
    back = v2g.V2GRegularizer(reg.config, teacher=_DepthMapTeacher(cams, depth))
    back.load_state_dict(reg.state_dict(include_cache=True))
    assert torch.equal(back._clips["c"].far, reg._clips["c"].far)


def test_a_checkpoint_without_the_mask_rebuilds_it():
    """A checkpoint written before the rule has no mask, yet its config reads back with the rule on: the mask is
    rebuilt from the cached flows (in the pixels of the teacher's frames when the checkpoint records their width;
    else at the render width, with a warning), never left off silently."""
    cams, depth = _sky_scene()
    cfg = v2g.V2GConfig(reference_width=None, warmup_updates=0, infinity_radius=0)
    fine = torch.nn.functional.interpolate(indexed_frames(5, H, W), scale_factor=2, mode="nearest")
    for frames, teacher_width in ((indexed_frames(5, H, W), W), (fine, 2 * W)):
        reg = v2g.V2GRegularizer(cfg, teacher=_DepthMapTeacher(cams, depth))
        reg.add_clip(frames, cams, clip_id="c")
        assert reg._clips["c"].teacher_width == teacher_width
        state = reg.state_dict(include_cache=True)
        del state["clips"]["c"]["far"]
        back = v2g.V2GRegularizer(cfg, teacher=_DepthMapTeacher(cams, depth))
        back.load_state_dict(state)
        assert torch.equal(back._clips["c"].far, reg._clips["c"].far)
    old_state = reg.state_dict(include_cache=True)  # the 2x clip, as a checkpoint from before the rule
    del old_state["clips"]["c"]["far"], old_state["clips"]["c"]["teacher_width"]
    back = v2g.V2GRegularizer(cfg, teacher=_DepthMapTeacher(cams, depth))
    with pytest.warns(RuntimeWarning, match="teacher's frame width"):
        back.load_state_dict(old_state)
    rebuilt = back._clips["c"].far
    assert rebuilt is not None and bool(rebuilt[:, :, : H // 2].all())  # the sky, at twice the tolerance
    assert bool((rebuilt | ~reg._clips["c"].far).all())  # a looser tolerance only adds pixels
    # the recorded width matters: a plane at 1.5 x the tolerance's parallax is far for a render-size teacher only
    cams3 = look_cameras(3, H, W, step=0.3, yaw=0.0)
    plane = torch.full((1, 1, H, W), 1.0, dtype=torch.float64)
    rays, offset = _pairs(cams3, 1, [0, 2])
    weight = _inside(plane, cams3, 1, [0, 2])
    grid = v2g.pixel_grid(H, W, dtype=torch.float64)
    p = teacher_parallax(grid + _flows(plane, cams3, 1, [0, 2]), rays, offset, weight)
    parallax = float(p[weight.sum(0, keepdim=True) > 0].max())
    cfg = v2g.V2GConfig(reference_width=None, infinity_parallax_px=1.5 * parallax, infinity_radius=0)
    fine3 = torch.nn.functional.interpolate(indexed_frames(3, H, W), scale_factor=2, mode="nearest")
    reg = v2g.V2GRegularizer(cfg, teacher=_DepthMapTeacher(cams3, plane))
    reg.add_clip(fine3, cams3, clip_id="c")
    valid = reg._clips["c"].records[(1, 0)].code > 0
    marked = {}
    for recorded in (True, False):
        state = reg.state_dict(include_cache=True)
        del state["clips"]["c"]["far"]
        if not recorded:
            del state["clips"]["c"]["teacher_width"]
        back = v2g.V2GRegularizer(cfg, teacher=_DepthMapTeacher(cams3, plane))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            back.load_state_dict(state)
        marked[recorded] = float(back._clips["c"].far[1][valid].double().mean())
    assert marked[True] < 1.5 / W and marked[False] == 1.0


@pytest.mark.parametrize("radius", [0, 1, 3])
def test_the_far_mask_spreads_by_the_radius_and_only_from_weighted_pixels(radius: int):
    on = _sky_regularizer(0.5, infinity_radius=radius)
    far = on._clips["c"].far[2, 0]
    assert bool(far[: H // 2 + radius].all())
    row = far[H // 2 + radius, 4:-4]  # beyond the band (away from the image sides, which no pair reaches)
    assert not bool(row.any())


def test_an_all_sky_clip_is_skipped_with_the_reason():
    cams = look_cameras(5, H, W, step=0.3, yaw=0.0)
    sky = torch.full((1, 1, H, W), 1e9, dtype=torch.float64)
    reg = v2g.V2GRegularizer(
        v2g.V2GConfig(reference_width=None, warmup_updates=0), teacher=_DepthMapTeacher(cams, sky)
    )
    reg.add_clip(indexed_frames(5, H, W), cams, clip_id="c")
    near = torch.full((1, 1, H, W), 2.5)
    out = reg.step(render_depth=lambda c, grad: near.expand(len(c), 1, H, W).clone().requires_grad_(grad))
    assert "infinity" in out.info["skipped"] and out.info["infinity_coverage"] == 1.0
    assert float(out.loss) == 0.0
