"""Shared helpers of the pipeline tests. A tiny scene: a ground-truth Gaussian scene rendered into a COLMAP folder on disk.

8 cameras on an arc look at ~120 coloured Gaussians; the images are the CPU renderer's output (so a perfect model
exists), ``depth_gt`` its expected depth, the SfM points the true centres with tracks in every view that sees them.
The fixtures in ``conftest.py`` build it once per test session (about a second) at 32 x 24 pixels.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from v2g.reference_pipelines.config import PipelineConfig
from v2g.reference_pipelines.data.colmap import write_colmap
from v2g.reference_pipelines.loop.trajectories import look_at
from v2g.reference_pipelines.render import make_renderer

WIDTH, HEIGHT, VIEWS = 32, 24, 8


def tiny_gt_gaussians() -> dict[str, torch.Tensor]:
    """The ground-truth Gaussians of the tiny scene (activated values, dataset frame, plain RGB colours)."""
    g = torch.Generator().manual_seed(0)
    n = 120
    means = torch.rand(n, 3, generator=g) * 2.0 - 1.0
    means[:, 1] *= 0.5
    quats = torch.nn.functional.normalize(torch.randn(n, 4, generator=g), dim=-1)
    scales = torch.full((n, 3), 0.12) * (0.5 + torch.rand(n, 3, generator=g))
    return {
        "means": means,
        "quats": quats,
        "scales": scales,
        "opacities": torch.full((n,), 0.9),
        "rgb": torch.rand(n, 3, generator=g),
    }


def build_tiny_scene(root: Path) -> Path:
    gt = tiny_gt_gaussians()
    means, quats, scales, opac, rgb = gt["means"], gt["quats"], gt["scales"], gt["opacities"], gt["rgb"]
    n = len(means)
    angles = torch.linspace(-0.6, 0.6, VIEWS, dtype=torch.float64)
    eyes = torch.stack([3.0 * torch.sin(angles), torch.full_like(angles, -0.4), -3.0 * torch.cos(angles)], -1)
    w2c = look_at(
        eyes, torch.zeros(3, dtype=torch.float64), torch.tensor([0.0, -1.0, 0.0], dtype=torch.float64)
    )
    K = torch.tensor([[28.0, 0, WIDTH / 2], [0, 28.0, HEIGHT / 2], [0, 0, 1]], dtype=torch.float64).expand(
        VIEWS, 3, 3
    )
    with torch.no_grad():
        out = make_renderer("cpu")(means, quats, scales, opac, rgb, w2c.float(), K.float(), WIDTH, HEIGHT)
    names = [f"v{i:02d}.png" for i in range(VIEWS)]
    (root / "images").mkdir(parents=True)
    (root / "depth_gt").mkdir()
    for i, name in enumerate(names):
        img = (out.rgb[i].clamp(0, 1).permute(1, 2, 0).numpy() * 255 + 0.5).astype(np.uint8)
        cv2.imwrite(str(root / "images" / name), img[..., ::-1])
        np.save(root / "depth_gt" / f"v{i:02d}.npy", out.depth[i, 0].numpy().astype(np.float32))
    tracks = []
    for p in range(n):
        x = w2c[:, :3, :3] @ means[p].double() + w2c[:, :3, 3]
        uv = (K @ x[..., None])[..., 0]
        uv = uv[:, :2] / uv[:, 2:]
        tracks.append(
            [
                (i, uv[i].numpy())
                for i in range(VIEWS)
                if x[i, 2] > 0 and 0 <= uv[i, 0] < WIDTH and 0 <= uv[i, 1] < HEIGHT
            ]
        )
    write_colmap(
        root, names, K.numpy(), w2c.numpy(), HEIGHT, WIDTH, means.double().numpy(), rgb.numpy(), tracks
    )
    return root


def tiny_config(**loop: object) -> PipelineConfig:
    """A few-step schedule that still visits every phase: initial training, two rounds, densification, resets."""
    cfg = PipelineConfig(seed=0)
    cfg.loop.iterations_initial = 12
    cfg.loop.rounds = 2
    cfg.loop.iterations_per_round = 6
    cfg.loop.clip_frames = 5
    cfg.loop.clips_per_round = 1
    cfg.loop.checkpoint_every = 0
    cfg.loop.log_every = 1
    # opacity resets need ~100 steps to recover (unit-tested in gs/test_densify.py): off here
    cfg.densify.start, cfg.densify.every, cfg.densify.stop, cfg.densify.reset_every = 4, 4, 20, 0
    cfg.optim.sh_degree, cfg.optim.sh_degree_every = 1, 8
    for k, v in loop.items():
        setattr(cfg.loop, k, v)
    cfg.validate()
    return cfg


def train_argv(data: Path, out: Path, *extra: str) -> list[str]:
    """``bi-flowgs train`` on the tiny scene: 3 views, no restorer, 12 steps at full size, quiet."""
    return [
        "train",
        "--data",
        str(data),
        "--views",
        "3",
        "--out",
        str(out),
        "--restorer",
        "none",
        "--iterations",
        "12",
        "--downscale",
        "1",
        "--quiet",
        *extra,
    ]


# three scenes for multi-scene benches: the tiny scene with three train / test splits (so their figures differ)
THREE_SPLITS = {
    "a": {"train_3": ["v01.png", "v03.png", "v06.png"], "test": ["v00.png", "v04.png", "v07.png"]},
    "b": {"train_3": ["v00.png", "v02.png", "v05.png"], "test": ["v01.png", "v04.png", "v07.png"]},
    "c": {"train_3": ["v02.png", "v04.png", "v07.png"], "test": ["v00.png", "v03.png", "v06.png"]},
}
#: what depends on when and where a run ran, not on what it computed (``load``: the load average around a run)
TIMING_KEYS = {"ms_per_step", "ms_per_step_base", "seconds", "restore_seconds", "machine", "load"}


def build_three_tiny_scenes(root: Path) -> list[Path]:
    """Folders ``root/a``, ``root/b``, ``root/c``: the tiny scene with the splits of :data:`THREE_SPLITS`."""
    import json
    import shutil

    first = build_tiny_scene(root / "a")
    out = []
    for name, split in THREE_SPLITS.items():
        d = root / name
        if not d.exists():
            shutil.copytree(first, d)
        (d / "split.json").write_text(json.dumps(split))
        out.append(d)
    return out


def timing_free_reports(out: Path) -> dict[str, object]:
    """Every ``results.json`` under a bench report folder (the aggregate and each scene's), timings removed and NaN
    (a statistic over no update) replaced by a marker, so that equal reports compare equal."""
    import json
    import math

    def strip(obj: object) -> object:
        if isinstance(obj, dict):
            return {k: strip(v) for k, v in obj.items() if k not in TIMING_KEYS}
        if isinstance(obj, float) and math.isnan(obj):
            return "NaN"
        return [strip(v) for v in obj] if isinstance(obj, list) else obj

    return {
        str(f.relative_to(out)): strip(json.loads(f.read_text())) for f in sorted(out.rglob("results.json"))
    }


def legacy_pseudo_layout(store: Any) -> tuple[dict[str, Any] | None, dict[str, torch.Tensor]]:
    """A :class:`~v2g.reference_pipelines.loop.pseudo_views.PseudoViews` in the checkpoint layout written before it
    existed: ``("pseudo" entry, "depth_cache" entry)``, a flat buffer (None when empty) and ``"clip/t"`` depths."""
    views = [store.view(i) for i in range(len(store))]
    buffer = (
        {
            "frames": torch.cat([v.frame for v in views]),
            "K": torch.cat([v.K for v in views]),
            "w2c": torch.cat([v.w2c for v in views]),
            "clip_ids": [v.clip_id for v in views],
            "frame_index": [v.t for v in views],
        }
        if views
        else None
    )
    depths = {f"{c['clip_id']}/{t}": d for c in store.state_dict()["clips"] for t, d in c["depths"].items()}
    return buffer, depths


def assert_same_state(a: object, b: object, where: str = "state") -> None:
    """Asserts two nested state dicts (dicts, lists, tensors, plain values) are equal, tensors bitwise."""
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a.cpu(), b.cpu()), where
    elif isinstance(a, dict):
        assert isinstance(b, dict) and list(a) == list(b), (where, list(a), b)
        for k in a:
            assert_same_state(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, (list, tuple)):
        assert isinstance(b, (list, tuple)) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same_state(x, y, f"{where}[{i}]")
    else:
        assert a == b, (where, a, b)


class StopAtCoRefinement(Exception):
    """Raised by :func:`record_teachers`' patched ``CoRefinement.__init__``: the run stops where it is built."""


def record_teachers(monkeypatch: Any) -> list[Any]:
    """Patch ``CoRefinement.__init__`` to record the ``teacher=`` it is given and raise :class:`StopAtCoRefinement`.

    Returns:
        The list the teachers are appended to, one per co-refinement built.
    """
    from v2g.reference_pipelines.loop import corefine

    given: list[Any] = []

    def record(self: Any, *args: Any, teacher: Any = None, **kwargs: Any) -> None:
        given.append(teacher)
        raise StopAtCoRefinement

    monkeypatch.setattr(corefine.CoRefinement, "__init__", record)
    return given
