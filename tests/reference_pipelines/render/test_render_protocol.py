"""The renderer protocol, the output container and the backend factory."""

from __future__ import annotations

import pytest
import torch
from v2g.reference_pipelines.render import RenderOutput, make_renderer

from v2g.errors import ConfigError


def test_make_renderer_rejects_unknown_backend() -> None:
    with pytest.raises(ConfigError, match="expected backend 'cpu', 'cuda' or 'auto', got 'opengl'"):
        make_renderer("opengl")


def test_render_output_properties() -> None:
    radii = torch.tensor([[0, 2, 5], [1, 0, 0]], dtype=torch.int32)
    out = RenderOutput(
        rgb=torch.zeros(2, 3, 4, 5),
        depth=torch.zeros(2, 1, 4, 5),
        alpha=torch.zeros(2, 1, 4, 5),
        means2d=torch.zeros(2, 3, 2),
        radii=radii,
        width=5,
        height=4,
    )
    assert out.n_cameras == 2
    assert out.visible.tolist() == [[False, True, True], [True, False, False]]
    info = out.strategy_info()
    assert info["radii"].shape == (2, 3, 2)
    assert torch.equal(info["radii"].max(dim=-1).values, radii)
    assert (info["width"], info["height"], info["n_cameras"]) == (5, 4, 2)
