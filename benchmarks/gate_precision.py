"""Are the trust gates right? Their precision against the true flow, on a finished bench or train run.

For the last round's restored clips stored in a run's checkpoint (oracle restorers: the scene's oracle gives the
true depth at the clip cameras), every frame pair at strides 1 and 2, both directions: the default teacher's flow
and reliability, the run's final geometry (rendered depth), and the default trust gates evaluated once with that
geometry, the infinity rule's far mask (from all pairs of each source frame, as the regularizer builds it) included.
Prints, over the pixels where the true flow is defined (finite true depth):

  * how often the teacher is closer to the true flow than the geometry, on its confident pixels, on those the gates
    keep (and weighted by the gated weight), and on those they reject;
and over the sky (true depth 0: at infinity, where the true flow is the flow of a point at infinite depth):

  * the share of the gated weight that falls there, and the teacher's and the geometry's error against the flow at
    infinity, weighted by the gated weight.

Run on the run *without* V2G to ask whether the gates would have found the teacher's knowledge; on a V2G run to see
what it supervised at the end. Prints the machine; never asserts.

The gates are ``V2GConfig()``'s unless ``--v2g`` gives the bench's method options (``@paper``, ``@ungated``,
``@FIELD=VALUE``, e.g. ``--v2g @arbitration_margin=0.0025@arbitration_relative_margin=0.3``).

Usage::

    python benchmarks/gate_precision.py RUN_FOLDER [RUN_FOLDER ...] [--v2g OPTIONS]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import describe_machine

import v2g
from v2g.flow import pair_rays, pixel_grid
from v2g.parallax import far_mask
from v2g.reliability import geometry_landing, trust_gates


def _round_of(clip_id: str) -> int:
    return int(clip_id[1:].split("c")[0])  # "r1c0" -> 1


def gate_precision(run_dir: Path, config: v2g.V2GConfig | None = None) -> dict[str, float]:
    """The figures above for one run folder (see the module docstring), under ``config`` (default ``V2GConfig()``):
    its teacher-reliability settings set the confident pixels, its gates what they keep."""
    from v2g.reference_pipelines.gs.checkpoint import load_checkpoint
    from v2g.reference_pipelines.restorers.protocol import ClipToRestore
    from v2g.reference_pipelines.runs import RunFolder
    from v2g.reference_pipelines.session import make_restorer_for

    trained = RunFolder(run_dir).load()
    clips = load_checkpoint(run_dir / "checkpoint.pt")["pseudo"]["clips"]
    last = max(_round_of(c["clip_id"]) for c in clips)
    oracle = make_restorer_for("oracle", None, trained.scene)
    cfg, teacher = config if config is not None else v2g.V2GConfig(), v2g.DISTeacher()
    sums = dict.fromkeys(
        (
            "conf",
            "conf_better",
            "kept",
            "kept_better",
            "rej",
            "rej_better",
            "w",
            "w_better",
            "w_all",
            "w_sky",
        ),
        0.0,
    )
    sums.update(sky_t=0.0, sky_g=0.0)
    for clip in (c for c in clips if _round_of(c["clip_id"]) == last):
        frames = clip["frames"].float()
        n, _, height, width = frames.shape
        cams = v2g.Cameras(clip["K"].double(), clip["w2c"].double(), height, width)
        empty = torch.zeros(n, 1, height, width)
        _, true_depth = oracle.restore_with_depth(
            ClipToRestore(frames=frames, depths=empty, alphas=empty, cameras=cams)
        )
        true_depth = true_depth.float()
        depth = (
            trained.trainer.render_chunked(cams.K.float(), cams.w2c.float(), width, height)
            .depth.float()
            .cpu()
        )
        grid = pixel_grid(height, width)
        cams32 = cams.to(dtype=torch.float32)
        teach: dict[tuple[int, int], tuple[torch.Tensor, torch.Tensor]] = {}  # (i, j) -> flow, weight
        for stride in (1, 2):
            first, second = torch.arange(n - stride), torch.arange(stride, n)
            for src, dst in ((first, second), (second, first)):
                fw, bw = teacher(frames[src], frames[dst]).float(), teacher(frames[dst], frames[src]).float()
                valid, conf = v2g.teacher_reliability(fw, bw, **cfg.reliability_kwargs(width))
                for k in range(len(src)):
                    teach[(int(src[k]), int(dst[k]))] = fw[[k]], (valid.float() * conf**cfg.gamma)[[k]]
        far: dict[int, torch.Tensor | None] = dict.fromkeys(range(n))
        for i in range(n) if cfg.infinity_parallax_px is not None else ():
            pairs = [(key, val) for key, val in teach.items() if key[0] == i]
            rays, offsets = zip(*(pair_rays(cams32[[i]], cams32[[j]]) for (_, j), _ in pairs))
            far[i] = far_mask(
                torch.cat([grid + f for _, (f, _) in pairs]),
                torch.cat(rays),
                torch.cat(offsets),
                torch.cat([w for _, (_, w) in pairs]),
                tolerance=cfg.infinity_parallax_px,
                radius=cfg.infinity_radius,
            )
        for stride in (1, 2):
            first, second = torch.arange(n - stride), torch.arange(stride, n)
            for src, dst in ((first, second), (second, first)):
                fw = torch.cat([teach[(int(i), int(j))][0] for i, j in zip(src, dst)])
                weight = torch.cat([teach[(int(i), int(j))][1] for i, j in zip(src, dst)])
                truth, truth_ok = v2g.geometry_induced_flow(
                    true_depth[src], cams[src], cams[dst], depth_dst=true_depth[dst]
                )
                for k in range(len(src)):
                    i, j = int(src[k]), int(dst[k])
                    rays, offset = pair_rays(cams32[[i]], cams32[[j]])
                    landing, ok = geometry_landing(depth[[i]], rays, offset, (height, width))
                    gated, _ = trust_gates(
                        weight[[k]],
                        grid + fw[[k]],
                        landing,
                        ok,
                        frame_src=frames[[i]],
                        frame_dst=frames[[j]],
                        depth_src=depth[[i]],
                        depth_dst=depth[[j]],
                        far=far[i],
                        **cfg.gate_kwargs(),
                    )
                    err_t = (fw[[k]] - truth[[k]]).norm(dim=1, keepdim=True)
                    err_g = (landing - grid - truth[[k]]).norm(dim=1, keepdim=True)
                    better = (err_t < err_g).float()
                    confident = (weight[[k]] > 0) & ok
                    base, kept = confident & truth_ok[[k]], gated > 0
                    for name, mask in (("conf", base), ("kept", base & kept), ("rej", base & ~kept)):
                        sums[name] += float(mask.sum())
                        sums[f"{name}_better"] += float((better * mask).sum())
                    sums["w"] += float((gated * base).sum())
                    sums["w_better"] += float((gated * better * base).sum())
                    sky = confident & (true_depth[[i]] <= 0)
                    at_infinity, _ = v2g.geometry_induced_flow(
                        torch.full_like(depth[[i]], 1e6), cams[[i]], cams[[j]]
                    )
                    sums["w_all"] += float((gated * confident).sum())
                    sums["w_sky"] += float((gated * sky).sum())
                    sums["sky_t"] += float(
                        (gated * sky * (fw[[k]] - at_infinity).norm(dim=1, keepdim=True)).sum()
                    )
                    sums["sky_g"] += float(
                        (gated * sky * (landing - grid - at_infinity).norm(dim=1, keepdim=True)).sum()
                    )
    ratio = lambda a, b: sums[a] / sums[b] if sums[b] > 0 else float("nan")  # noqa: E731
    return {
        "teacher_better_confident": ratio("conf_better", "conf"),
        "kept_share": ratio("kept", "conf"),
        "teacher_better_kept": ratio("kept_better", "kept"),
        "teacher_better_kept_weighted": ratio("w_better", "w"),
        "teacher_better_rejected": ratio("rej_better", "rej"),
        "sky_share_of_gated_weight": ratio("w_sky", "w_all"),
        "sky_teacher_epe_at_infinity": ratio("sky_t", "w_sky"),
        "sky_geometry_epe_at_infinity": ratio("sky_g", "w_sky"),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+", type=Path, help="run folders (bench runs with an oracle restorer)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument(
        "--v2g", default="", metavar="OPTIONS", help="the bench's V2G method options, e.g. @ungated"
    )
    args = ap.parse_args(argv)
    from v2g.reference_pipelines.bench.methods import parse_method
    from v2g.reference_pipelines.bench.runner import v2g_config

    options = args.v2g if args.v2g.startswith("@") or not args.v2g else f"@{args.v2g}"
    config = v2g_config(parse_method(f"v2g:oracle{options}"), seed=0)
    torch.set_num_threads(args.threads)
    print(describe_machine())
    print(f"gates: V2GConfig(){options or ' (the defaults)'}")
    for run in args.runs:
        figures = gate_precision(run, config)
        print(run)
        for key, value in figures.items():
            print(f"  {key:<32} {value:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
