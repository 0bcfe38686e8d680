"""The sky at infinity: its frame, rays, map layout (known answers, wrap-around, gradcheck), no parallax, and its
place in the trainer (compositing, updates, checkpoints, errors)."""

from __future__ import annotations

import copy
import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from v2g.reference_pipelines.config import PipelineConfig
from v2g.reference_pipelines.gs.gaussians import GaussianModel
from v2g.reference_pipelines.gs.sky import SkyMap, ray_directions, sample_sky, sky_basis
from v2g.reference_pipelines.gs.trainer import SceneTrainer
from v2g.reference_pipelines.render import make_renderer

from v2g.errors import ConfigError

K1 = torch.tensor([[[40.0, 0.0, 16.0], [0.0, 40.0, 12.0], [0.0, 0.0, 1.0]]])
W, H = 32, 24


def _rotation(axis: torch.Tensor, angle: float) -> torch.Tensor:
    a = axis / axis.norm()
    x = torch.tensor([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]], dtype=axis.dtype)
    return torch.eye(3, dtype=axis.dtype) + math.sin(angle) * x + (1 - math.cos(angle)) * x @ x


def _w2c(R: torch.Tensor, centre: torch.Tensor) -> torch.Tensor:
    m = torch.eye(4, dtype=R.dtype)
    m[:3, :3], m[:3, 3] = R, -R @ centre
    return m


def _direction(basis: torch.Tensor, elevation: float, azimuth: float) -> torch.Tensor:
    e1, e2, up = basis
    d = math.cos(elevation) * (math.cos(azimuth) * e1 + math.sin(azimuth) * e2) + math.sin(elevation) * up
    return d.reshape(1, 1, 1, 3)


@given(st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3).filter(lambda v: sum(x * x for x in v) > 1e-2))
@settings(max_examples=40, deadline=None)
def test_the_frame_is_orthonormal_right_handed_with_up_last(up: list[float]) -> None:
    u = torch.tensor(up, dtype=torch.float64)
    b = sky_basis(u)
    assert torch.allclose(b @ b.T, torch.eye(3, dtype=torch.float64), atol=1e-12)
    assert float(torch.linalg.det(b)) == pytest.approx(1.0, abs=1e-12)
    assert torch.allclose(b[2], u / u.norm(), atol=1e-12)


@pytest.mark.parametrize("up", [[0.0, 0.0, 0.0], [float("nan"), 0.0, 1.0], [1.0, 2.0]])
def test_a_degenerate_up_is_refused(up: list[float]) -> None:
    with pytest.raises(ConfigError, match="sky_basis: expected up as a finite non-zero 3-vector"):
        sky_basis(torch.tensor(up))


def test_rays_pass_through_the_pixel_centres() -> None:
    g = torch.Generator().manual_seed(0)
    R = _rotation(torch.randn(3, generator=g, dtype=torch.float64), 0.7)
    centre = torch.tensor([0.3, -1.0, 2.0], dtype=torch.float64)
    K = K1.double()
    d = ray_directions(K, _w2c(R, centre)[None], W, H)
    assert d.shape == (1, H, W, 3)
    assert torch.allclose(d.norm(dim=-1), torch.ones(1, H, W, dtype=torch.float64))
    point = centre + 3.7 * d[0]  # (H, W, 3) points along each ray, projected back into the camera
    cam = point @ R.T + (-R @ centre)
    uv = (cam @ K[0].T)[..., :2] / (cam @ K[0].T)[..., 2:]
    v, u = torch.meshgrid(torch.arange(H) + 0.5, torch.arange(W) + 0.5, indexing="ij")
    assert torch.allclose(uv, torch.stack([u, v], -1).double(), atol=1e-9)
    assert bool((cam[..., 2] > 0).all())  # in front of the camera


def test_texel_centres_read_their_texel_the_seam_wraps_and_below_the_horizon_is_fixed() -> None:
    h, w = 4, 8
    tex = torch.arange(3 * h * w, dtype=torch.float64).reshape(3, h, w)
    below = torch.tensor([-1.0, -2.0, -3.0], dtype=torch.float64)
    basis = sky_basis(torch.tensor([0.2, -1.0, 0.1], dtype=torch.float64))

    def at(elevation: float, azimuth: float) -> torch.Tensor:
        return sample_sky(tex, basis, _direction(basis, elevation, azimuth), below)[0, :, 0, 0]

    row_step, col_step = 0.5 * math.pi / h, 2 * math.pi / w
    for r in range(h):
        for k in range(w):
            assert torch.allclose(
                at(math.pi / 2 - (r + 0.5) * row_step, -math.pi + (k + 0.5) * col_step),
                tex[:, r, k],
                atol=1e-9,
            ), (r, k)
    # on the seam (azimuth +-pi) the colour is halfway between the last and the first column: no clamp, no jump
    for azimuth in (math.pi - 1e-12, -math.pi + 1e-12):
        assert torch.allclose(
            at(math.pi / 2 - 1.5 * row_step, azimuth), (tex[:, 1, 0] + tex[:, 1, w - 1]) / 2, atol=1e-6
        )
    # halfway between two texel centres in elevation: the mean of the two rows
    assert torch.allclose(
        at(math.pi / 2 - 2.0 * row_step, -math.pi + 2.5 * col_step),
        (tex[:, 1, 2] + tex[:, 2, 2]) / 2,
        atol=1e-9,
    )
    # from the last row's centre down to the horizon the last row; below it the fixed colour, whatever the texture
    assert torch.allclose(at(1e-9, -math.pi + 3.5 * col_step), tex[:, h - 1, 3], atol=1e-9)
    for elevation in (-1e-6, -0.3, -math.pi / 2 + 1e-6):
        assert torch.equal(at(elevation, 0.4), below)
    dirs = torch.nn.functional.normalize(torch.randn(1, 4, 4, 3, dtype=torch.float64), dim=-1)
    low = (dirs @ basis[2]) < 0
    got = sample_sky(tex + 100.0, basis, dirs, below)
    assert bool(low.any()) and torch.equal(got.permute(0, 2, 3, 1)[low], below.expand(int(low.sum()), 3))


def test_gradcheck_in_the_texture() -> None:
    g = torch.Generator().manual_seed(1)
    tex = torch.rand(3, 4, 6, generator=g, dtype=torch.float64, requires_grad=True)
    basis = sky_basis(torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
    dirs = torch.nn.functional.normalize(torch.randn(2, 3, 5, 3, generator=g, dtype=torch.float64), dim=-1)
    below = torch.zeros(3, dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda t: sample_sky(t, basis, dirs, below), (tex,))


@given(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0), st.floats(-3.0, 3.0), st.floats(0.0, 2 * math.pi))
@settings(max_examples=25, deadline=None)
def test_the_sky_has_no_parallax(x: float, y: float, z: float, angle: float) -> None:
    """A point at infinity: moving the camera without turning it leaves the sky unchanged."""
    sky = SkyMap(torch.tensor([0.0, -1.0, 0.0]), 6, 12)
    with torch.no_grad():
        sky.texture.copy_(torch.rand(3, 6, 12, generator=torch.Generator().manual_seed(2)))
    R = _rotation(torch.tensor([0.3, 1.0, -0.2]), angle).float()
    a = sky(K1, _w2c(R, torch.zeros(3))[None], W, H)
    b = sky(K1, _w2c(R, torch.tensor([x, y, z]))[None], W, H)
    assert torch.allclose(a, b, atol=1e-5)


def test_a_small_map_is_refused() -> None:
    with pytest.raises(ConfigError, match="at least 2 x 2 texels, got 1 x 8; set loop.sky_size"):
        SkyMap(torch.tensor([0.0, 0.0, 1.0]), 1, 8)


def _trainer(
    sky: bool = True, n: int = 12, opacity: float = 0.0, up: tuple[float, ...] = (0.0, -1.0, 0.0)
) -> SceneTrainer:
    g = torch.Generator().manual_seed(0)
    params = {
        "means": torch.randn(n, 3, generator=g) * 0.3 + torch.tensor([0.0, 0.0, 3.0]),
        "scales": torch.full((n, 3), math.log(0.1)),
        "quats": torch.nn.functional.normalize(torch.randn(n, 4, generator=g), dim=-1),
        "opacities": torch.full((n,), opacity),
        "sh0": torch.rand(n, 1, 3, generator=g),
        "shN": torch.zeros(n, 15, 3),
    }
    cfg = PipelineConfig()
    cfg.densify.start = 10_000
    cfg.loop.sky, cfg.loop.sky_size, cfg.loop.background = sky, (4, 8), (0.2, 0.4, 0.6)
    return SceneTrainer(
        GaussianModel(params), cfg, make_renderer("cpu"), 1.0, "cpu", sky_up=torch.tensor(up) if sky else None
    )


def test_renders_are_composited_over_the_sky_instead_of_the_background() -> None:
    tr, plain = _trainer(sky=True), _trainer(sky=False)
    with torch.no_grad():
        tr.sky.texture.copy_(torch.rand(3, 4, 8, generator=torch.Generator().manual_seed(3)))
        out, ref = tr.render(K1, torch.eye(4)[None], W, H), plain.render(K1, torch.eye(4)[None], W, H)
    sky = tr.sky(K1, torch.eye(4)[None], W, H)
    assert 0.05 < float(out.alpha.mean()) < 0.95  # some of both
    below = (ray_directions(K1, torch.eye(4)[None], W, H) @ tr.sky.basis[2]) < 0
    assert 0 < int(below.sum()) < below.numel()  # the horizon crosses the view: the background below it
    background = torch.tensor(plain.cfg.loop.background).view(1, 3, 1, 1)
    gaussians = ref.rgb - (1 - ref.alpha) * background
    assert torch.allclose(out.rgb, gaussians + (1 - out.alpha) * sky, atol=1e-6)
    assert torch.equal(out.depth, ref.depth) and torch.equal(out.alpha, ref.alpha)


def test_a_step_fits_the_sky_where_no_gaussian_covers_it() -> None:
    tr = _trainer(opacity=-20.0, up=(0.0, 0.0, 1.0))  # no Gaussian visible; the camera looks at the zenith
    target = torch.full((1, 3, H, W), 0.8)
    first = tr.train_step(K1, torch.eye(4)[None], target, [1.0]).base_loss
    for _ in range(30):
        last = tr.train_step(K1, torch.eye(4)[None], target, [1.0]).base_loss
    assert last < 0.5 * first
    assert tr.sky.texture.grad is None  # cleared after the step, like the Gaussians'
    seen = tr.render(K1, torch.eye(4)[None], W, H).rgb
    seen = seen.detach()
    start = torch.tensor(tr.cfg.loop.background).view(1, 3, 1, 1).expand_as(seen)  # the map's initial colour
    assert float((seen - 0.8).abs().mean()) < float((start - 0.8).abs().mean())


def test_the_map_starts_at_the_background_and_keeps_it_where_no_training_ray_reached() -> None:
    assert torch.equal(SkyMap(torch.tensor([0.0, 0.0, 1.0]), 2, 4).texture, torch.zeros(3, 2, 4))
    tr = _trainer(opacity=-20.0, up=(0.0, 0.0, 1.0))  # no Gaussian visible
    background = torch.tensor(tr.cfg.loop.background).view(1, 3, 1, 1)
    assert torch.equal(tr.sky.texture, background[0].expand(3, 4, 8))
    # the training camera looks at the zenith: rows 0-1 of the 4 (elevations above 56 degrees)
    for _ in range(60):
        tr.train_step(K1, torch.eye(4)[None], torch.full((1, 3, H, W), 0.8), [1.0])
    basis = tr.sky.basis.double()
    forward = math.cos(math.radians(10.0)) * basis[0] + math.sin(math.radians(10.0)) * basis[2]
    down = -torch.nn.functional.normalize(basis[2] - (basis[2] @ forward) * forward, dim=0)
    R = torch.stack([torch.linalg.cross(down, forward), down, forward])
    side = _w2c(R, torch.zeros(3, dtype=torch.float64)).float()[None]  # 10 degrees up, elevations below 33
    with torch.no_grad():
        zenith, other = tr.render(K1, torch.eye(4)[None], W, H).rgb, tr.render(K1, side, W, H).rgb
    assert bool(((zenith - 0.8).abs() < 0.5 * (background - 0.8).abs()).all())  # learnt
    assert torch.allclose(other, background.expand_as(other), atol=1e-6)  # never reached: the background


def _seen_reference(basis: torch.Tensor, dirs: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """Texels with a positive bilinear weight, pixel by pixel, from the layout in the module docstring."""
    seen = torch.zeros(h, w, dtype=torch.bool)
    for d in dirs.reshape(-1, 3).double():
        x, y, z = (basis.double() @ d).tolist()
        elevation = math.asin(max(-1.0, min(1.0, z)))
        if elevation < 0:
            continue
        row = (1 - elevation / (math.pi / 2)) * h - 0.5  # in texel-centre units
        col = (math.atan2(y, x) + math.pi) / (2 * math.pi) * w - 0.5
        r0, c0 = math.floor(row), math.floor(col)
        for r, wr in ((r0, 1 - (row - r0)), (r0 + 1, row - r0)):
            for c, wc in ((c0, 1 - (col - c0)), (c0 + 1, col - c0)):
                if wr > 0 and wc > 0:
                    seen[min(max(r, 0), h - 1), c % w] = True
    return seen


def test_seen_texels_are_those_with_a_bilinear_weight_and_start_where_seen_sets_only_them() -> None:
    up = torch.tensor([0.0, 0.0, 1.0])
    sky = SkyMap(up, 4, 8, below=torch.tensor([0.2, 0.4, 0.6]))
    # the zenith camera's elevations are above 63 degrees: rows 0-1 (centres 79, 56)
    zenith = sky.seen_texels(K1, torch.eye(4)[None], W, H)
    assert torch.equal(zenith, torch.arange(4)[:, None].expand(4, 8) < 2)
    g = torch.Generator().manual_seed(5)
    for _ in range(3):
        R = _rotation(torch.randn(3, generator=g, dtype=torch.float64), float(torch.rand(1, generator=g)) * 3)
        w2c = _w2c(R, torch.randn(3, generator=g, dtype=torch.float64)).float()[None]
        for h, w in ((4, 8), (8, 64)):
            map_ = SkyMap(up, h, w)
            reference = _seen_reference(map_.basis, ray_directions(K1, w2c, W, H), h, w)
            assert torch.equal(map_.seen_texels(K1, w2c, W, H), reference)
    sky.start_where_seen(K1, torch.eye(4)[None], W, H)
    assert bool((sky.texture[:, zenith] == 0.5).all())
    assert torch.equal(sky.texture[:, ~zenith], torch.tensor([0.2, 0.4, 0.6])[:, None].expand(3, 16))


def test_a_nonfinite_sky_gradient_leaves_the_map_finite() -> None:
    tr = _trainer()
    tr.train_step(K1, torch.eye(4)[None], torch.full((1, 3, H, W), float("nan")), [1.0])
    assert bool(torch.isfinite(tr.sky.texture).all())


def test_the_sky_is_checkpointed_with_its_adam_and_refused_across_settings() -> None:
    tr = _trainer()
    for _ in range(3):
        tr.train_step(
            K1, torch.eye(4)[None], torch.rand(1, 3, H, W, generator=torch.Generator().manual_seed(4)), [1.0]
        )
    sd = copy.deepcopy(tr.state_dict())  # as a checkpoint file: on the CPU the state aliases the live tensors
    other = _trainer()
    other.load_state_dict(sd)
    assert torch.equal(other.sky.texture, tr.sky.texture) and torch.equal(other.sky.basis, tr.sky.basis)
    target = torch.rand(1, 3, H, W, generator=torch.Generator().manual_seed(5))
    tr.train_step(K1, torch.eye(4)[None], target, [1.0])
    other.train_step(K1, torch.eye(4)[None], target, [1.0])
    assert torch.equal(other.sky.texture, tr.sky.texture)  # Adam's moments came back too
    with pytest.raises(ConfigError, match="the checkpoint has a sky but loop.sky is off"):
        _trainer(sky=False).load_state_dict(sd)
    with pytest.raises(ConfigError, match="loop.sky is on but the checkpoint has no sky"):
        _trainer().load_state_dict(_trainer(sky=False).state_dict())
    bigger = _trainer()
    bigger.cfg.loop.sky_size = (8, 16)
    bigger.sky = SkyMap(torch.tensor([0.0, -1.0, 0.0]), 8, 16)
    with pytest.raises(ConfigError, match=r"sky map is \(4, 8\), loop.sky_size is \(8, 16\)"):
        bigger.load_sky(sd["sky"])


def test_the_sky_needs_an_up_direction() -> None:
    cfg = PipelineConfig()
    cfg.loop.sky = True
    model = _trainer(sky=False).model
    with pytest.raises(ConfigError, match="loop.sky needs sky_up"):
        SceneTrainer(model, cfg, make_renderer("cpu"), 1.0, "cpu")
