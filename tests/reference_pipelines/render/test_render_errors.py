"""Bad renderer input gets a clear error naming the argument, the expected and the actual value."""

from __future__ import annotations

import pytest
import torch
from v2g.reference_pipelines.render import make_renderer

from v2g.errors import ConfigError, DeviceError, ShapeError

from .render_helpers import make_cameras, make_scene

W, H = 8, 6


def _args(**over):
    m, q, s, o, c = make_scene(4, seed=0, dtype=torch.float32)
    vm, ks = make_cameras(2, W, H, dtype=torch.float32)
    args = {
        "means": m,
        "quats": q,
        "scales": s,
        "opacities": o,
        "colors": c,
        "viewmats": vm,
        "Ks": ks,
        "width": W,
        "height": H,
    }
    kw = {}
    for k, v in over.items():
        (args if k in args else kw)[k] = v
    return args, kw


def _render(**over):
    args, kw = _args(**over)
    return make_renderer("cpu")(*args.values(), **kw)


@pytest.mark.parametrize(
    ("over", "error", "match"),
    [
        ({"means": torch.zeros(4, 2)}, ShapeError, r"expected means of shape \(N, 3\), got \(4, 2\)"),
        ({"quats": torch.zeros(4, 3)}, ShapeError, r"expected quats of shape \(4, 4\), got \(4, 3\)"),
        ({"scales": torch.zeros(5, 3)}, ShapeError, r"expected scales of shape \(4, 3\), got \(5, 3\)"),
        ({"opacities": torch.zeros(4, 1)}, ShapeError, r"expected opacities of shape \(4\), got \(4, 1\)"),
        (
            {"viewmats": torch.zeros(2, 3, 4)},
            ShapeError,
            r"expected viewmats of shape \(C, 4, 4\), got \(2, 3, 4\)",
        ),
        ({"Ks": torch.zeros(1, 3, 3)}, ShapeError, r"expected Ks of shape \(2, 3, 3\), got \(1, 3, 3\)"),
        ({"means": torch.zeros(4, 3, dtype=torch.int64)}, ShapeError, r"expected means to be floating point"),
        ({"means": [[0.0] * 3] * 4}, ShapeError, r"expected means to be a torch.Tensor, got list"),
        ({"width": 0}, ConfigError, r"expected width to be a positive int, got 0"),
        ({"height": 6.0}, ConfigError, r"expected height to be a positive int, got 6.0"),
        (
            {"colors": torch.zeros(4, 16, 3)},
            ShapeError,
            r"expected colors of shape \(N, 3\) when sh_degree is None",
        ),
        ({"colors": torch.zeros(4, 4)}, ShapeError, r"expected colors of shape \(4, 3\), got \(4, 4\)"),
        (
            {"sh_degree": 4, "colors": torch.zeros(4, 25, 3)},
            ConfigError,
            r"expected sh_degree in 0..3 or None, got 4",
        ),
        (
            {"sh_degree": 1, "colors": torch.zeros(4, 3)},
            ShapeError,
            r"expected colors of shape \(4, K, 3\), got \(4, 3\)",
        ),
        (
            {"sh_degree": 2, "colors": torch.zeros(4, 4, 3)},
            ShapeError,
            r"sh_degree 2 needs colors with K >= 9",
        ),
        ({"backgrounds": torch.zeros(3)}, ShapeError, r"expected backgrounds of shape \(2, 3\), got \(3,\)"),
        (
            {"near_plane": 2.0, "far_plane": 1.0},
            ConfigError,
            r"expected 0 <= near_plane < far_plane, got near_plane=2.0",
        ),
        (
            {"Ks": torch.zeros(2, 3, 3, device="meta")},
            DeviceError,
            r"expected all tensors on one device.*Ks on meta",
        ),
    ],
)
def test_bad_input(over, error, match) -> None:
    with pytest.raises(error, match=match):
        _render(**over)


def test_errors_are_builtin_subclasses() -> None:
    with pytest.raises(ValueError):
        _render(width=-1)
