"""Both backends on the same scene, where a CUDA device and gsplat exist (skipped elsewhere, e.g. in CPU-only CI).

The tolerances allow for float32 and for gsplat's sequential products where we sum logarithms; they have not been
tuned on a device yet (no GPU was available when this was written).
"""

from __future__ import annotations

import pytest
import torch
from v2g.reference_pipelines.render import cuda_available
from v2g.reference_pipelines.render.cpu import CpuRenderer

from .render_helpers import make_cameras, make_scene

pytestmark = pytest.mark.skipif(
    not cuda_available(), reason="needs a CUDA device and gsplat (pip install 'v2g[cuda]')"
)

W, H = 64, 48


def test_cpu_backend_matches_gsplat_values_and_gradients() -> None:
    from v2g.reference_pipelines.render.cuda import GsplatRenderer

    scene = [t.float().cuda() for t in make_scene(300, seed=0, sh_k=16, scale=0.12)]
    vm, ks = (t.float().cuda() for t in make_cameras(2, W, H))
    bg = torch.tensor([[0.1, 0.2, 0.3], [0.9, 0.8, 0.7]], device="cuda")
    results = []
    for render in (GsplatRenderer(), CpuRenderer()):
        params = [t.clone().requires_grad_(True) for t in scene]
        out = render(*params, vm, ks, W, H, sh_degree=3, backgrounds=bg)
        out.means2d.retain_grad()
        loss = (out.rgb * 0.7).sum() + out.depth.sum() * 0.01 + out.alpha.sum() * 0.3
        loss.backward()
        results.append((out, [p.grad for p in params]))
    (ref, ref_grads), (ours, our_grads) = results
    assert ref.alpha.max() > 0.5
    torch.testing.assert_close(ours.rgb, ref.rgb, atol=1e-4, rtol=0)
    torch.testing.assert_close(ours.alpha, ref.alpha, atol=1e-4, rtol=0)
    torch.testing.assert_close(ours.depth, ref.depth, atol=2e-3, rtol=1e-4)
    torch.testing.assert_close(ours.means2d, ref.means2d, atol=1e-3, rtol=0)
    assert (ours.radii - ref.radii).abs().max() <= 1
    assert ((ours.radii > 0) != (ref.radii > 0)).float().mean() < 0.01
    torch.testing.assert_close(ours.means2d.grad, ref.means2d.grad, atol=1e-4, rtol=1e-2)
    for name, a, b in zip(["means", "quats", "scales", "opacities", "colors"], our_grads, ref_grads):
        scale = b.abs().max().clamp_min(1e-12)
        assert (a - b).abs().max() / scale < 1e-2, name
