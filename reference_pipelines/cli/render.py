"""``bi-flowgs render --run RUN [--data DIR] --split test --out OUT``: per-view RGB, depth (``.npy`` and a colour-mapped
PNG with a colour bar), alpha, the ground truth and the depth error against ``depth_gt``
(:mod:`..viz.views`), and an H.264 trajectory video, from a finished (or checkpointed) run."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

__all__ = ["add_render_parser"]


def add_render_parser(sub: Any) -> None:
    """Register ``bi-flowgs render`` on an ``argparse`` subparsers object."""
    p = sub.add_parser(
        "render",
        help="render a run's views (rgb, depth and depth-error png, depth/alpha npy, ground truth) and a trajectory mp4",
    )
    p.add_argument("--run", required=True, help="a run folder written by `bi-flowgs train` or the bench")
    p.add_argument(
        "--data", default=None, help="the run's scene folder (default: the one its config.json records)"
    )
    p.add_argument("--split", choices=("test", "train", "all"), default="test")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--frames", type=int, default=60, help="frames of the trajectory video (0: none)")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    p.set_defaults(func=_cmd_render)


def _cmd_render(args: argparse.Namespace) -> int:
    import numpy as np

    from ..loop.trajectories import ellipse_trajectory
    from ..runs import RunFolder
    from ..viz.video import write_video
    from ..viz.views import write_view_pictures

    run = RunFolder(Path(args.run)).load(None if args.data is None else Path(args.data), args.device)
    trainer, scene, split = run.trainer, run.scene, run.split
    indices = {"test": split.test, "train": split.train, "all": list(range(len(scene)))}[args.split]
    out = Path(args.out)
    for sub in ("rgb", "depth", "alpha"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    to_dataset = scene.normalization.depth_to_dataset if scene.normalization is not None else (lambda d: d)
    for i in indices:
        r = trainer.render_chunked(scene.K[i : i + 1], scene.w2c[i : i + 1], scene.width, scene.height)
        stem = Path(scene.names[i]).stem
        depth = to_dataset(r.depth[0, 0]).cpu()
        gt_depth = None if scene.depth_gt is None else to_dataset(scene.depth_gt[i].double()).float()
        write_view_pictures(
            out, stem, r.rgb[0].clamp(0, 1), depth, r.alpha[0, 0], gt_rgb=scene.image(i), gt_depth=gt_depth
        )
        np.save(out / "depth" / f"{stem}.npy", depth.numpy().astype(np.float32))
        np.save(out / "alpha" / f"{stem}.npy", r.alpha[0, 0].cpu().numpy().astype(np.float32))
    if args.frames > 0 and len(split.train) >= 2:
        traj = ellipse_trajectory(scene.K[split.train].double(), scene.w2c[split.train].double(), args.frames)
        r = trainer.render_chunked(traj.K.float(), traj.w2c.float(), scene.width, scene.height)
        write_video(out / "trajectory.mp4", r.rgb, fps=15)
    print(f"rendered {len(indices)} {args.split} view(s) into {out}")
    return 0
