"""The bench report folder: Markdown tables, PNG figures, ``results.json`` and a static ``index.html``.

Files (``V`` = training views):

- ``report.md`` / ``index.html``: settings, the identical-settings checks, the paper-style table per view
  setting (PSNR, SSIM, LPIPS, eight sparse-depth metrics, Geo. Avg vs the named baseline, ms/step; mean ±
  sample std over seeds), the dense-depth table where the scene has ``depth_gt``, V2G vs no-V2G per restorer /
  artefact family / lambda (Geo. Avg, PSNR and SSIM differences, ms/step of both, the term's share of the
  loss, how often the cap bound, mask coverage, teacher and student flow errors against ground-truth flow);
- ``curves_Vviews.png``: test PSNR and AbsRel (own valid SfM points) over iterations, mean over seeds;
- ``renders_Vviews.png``: ground truth and every method side by side (first seed): RGB and depth of the first
  test view (one depth colour range), and the reprojection-error map of the first pair (one colour scale);
- ``reprojection/Vviews/``: the heat maps of every method and pair, one colour scale for all of them;
- ``results.json``: every figure, per-seed results and fingerprints.
"""

from __future__ import annotations

import html
import math
from pathlib import Path
from typing import Any

import numpy as np

import v2g.eval as ve
from v2g.eval.table import COLUMNS, DEFAULT_COLUMNS

from ..evaluate import write_reprojection_maps
from .aggregate import scenes_markdown
from .plots import colorize_depth, label_tile, line_chart, tile_grid
from .suite import BenchSettings, to_json

__all__ = ["write_report"]


def _fmt(v: Any, digits: int = 3, pct: bool = False) -> str:
    if v is None:
        return "n/a"
    mean, spread = v if isinstance(v, (tuple, list)) else (v, None)
    if mean is None or (isinstance(mean, float) and math.isnan(mean)):
        return "n/a"
    scale = 100.0 if pct else 1.0
    text = f"{scale * mean:+.{digits}f}" if pct else f"{mean:.{digits}f}"
    if spread is not None:
        text += f" ± {scale * spread:.{digits}f}"
    return text + (" %" if pct else "")


def _md_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] + [":-:"] * (len(header) - 1)) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def _vs_table(result: dict[str, Any], views: int) -> str:
    vs = result["vs_no_v2g"][views]
    if not vs:
        return "_No V2G method with its no-V2G counterpart was run._\n"
    stats, teach = result["v2g_stats"][views], result["teacher"][views]
    header = [
        "V2G method",
        "vs (no V2G)",
        "Geo. Avg",
        "Geo. Avg dense",
        "ΔPSNR dB",
        "ΔSSIM",
        "ms/step V2G",
        "ms/step no V2G",
        "term share",
        "cap bound",
        "mask cover",
        "teacher EPE px",
        "student EPE px V2G",
        "student EPE px no V2G",
    ]
    rows = []
    for n, r in vs.items():
        s, t, tb = stats.get(n, {}), teach.get(n, {}), teach.get(r["baseline"], {})
        rows.append(
            [
                result["labels"][n],
                r["baseline"],
                _fmt(r["geo_avg"], 1, True),
                _fmt(r["dense_geo_avg"], 1, True),
                _fmt(r["d_psnr"], 2),
                _fmt(r["d_ssim"], 4),
                _fmt(r["ms_per_step"], 0),
                _fmt(r["ms_per_step_base"], 0),
                _fmt(s.get("mean_share"), 3),
                _fmt(s.get("cap_bind_rate"), 2),
                _fmt(s.get("mean_valid_fraction"), 2),
                _fmt(t.get("teacher_epe"), 2),
                _fmt(t.get("student_epe"), 2),
                _fmt(tb.get("student_epe"), 2),
            ]
        )
    per_metric = ["V2G method"] + [COLUMNS[k][0] for k in ve.DEPTH_METRICS]
    prow = [
        [result["labels"][n]] + [_fmt(r["improvements"][k], 1, True) for k in ve.DEPTH_METRICS]
        for n, r in vs.items()
    ]
    views_md = ""
    per = result.get("per_view", {}).get(views)
    if per:
        names = [row["view"] for row in next(iter(per.values()))]
        vheader = ["method (AbsRel per test view)"] + names
        vrows = [[result["labels"][n]] + [_fmt(row["abs_rel"], 4) for row in per[n]] for n in per]
        views_md = "\nSparse AbsRel per test view (pooled points of that view; first seed):\n\n" + _md_table(
            vheader, vrows
        )
    return (
        views_md
        + "\n"
        + _md_table(header, rows)
        + "\nPer-metric improvement of V2G over its no-V2G counterpart (sparse depth; "
        "positive = better):\n\n" + _md_table(per_metric, prow)
    )


def _figures(result: dict[str, Any], settings: BenchSettings, views: int, out: Path) -> list[str]:
    names = result["methods"]
    curves = result["curves"][views]
    psnr = line_chart(
        {n: [(c[0], c[1]) for c in curves[n]] for n in names},
        title=f"test PSNR, {views} views",
        xlabel="iteration",
        ylabel="PSNR dB",
    )
    absrel = line_chart(
        {n: [(c[0], c[2]) for c in curves[n]] for n in names},
        title=f"test AbsRel (own SfM points), {views} views",
        xlabel="iteration",
        ylabel="AbsRel",
    )
    files = [f"curves_{views}views.png"]
    ve.save_png(out / files[0], tile_grid([[psnr, absrel]]))
    ev = result["_eval_scenes"][views]
    seed = settings.seeds[0]
    runs = {n: result["_runs"][(views, seed, n)] for n in names}
    renders = {n: r.renders for n, r in runs.items()}
    vmax, maps = write_reprojection_maps(renders, ev, out / "reprojection" / f"{views}views")
    result.setdefault("reproj_vmax", {})[views] = vmax
    gt_d = ev.depth_gt[0, 0].numpy() if ev.depth_gt is not None else None
    ds = [r.depth[0, 0].numpy() for r in renders.values()] + ([gt_d] if gt_d is not None else [])
    valid = np.concatenate([d[np.isfinite(d) & (d > 0)] for d in ds])
    lo, hi = (np.percentile(valid, 2), np.percentile(valid, 98)) if valid.size else (0.0, 1.0)
    to8 = lambda x: (np.clip(x, 0, 1) * 255 + 0.5).astype(np.uint8)
    row_rgb = [label_tile(to8(ev.images[0].permute(1, 2, 0).numpy()), "ground truth")]
    row_d = [
        label_tile(
            colorize_depth(gt_d, lo, hi)
            if gt_d is not None
            else np.zeros_like(to8(ev.images[0].permute(1, 2, 0).numpy())),
            "depth_gt" if gt_d is not None else "no depth_gt",
        )
    ]
    row_e = [
        label_tile(np.full_like(to8(ev.images[0].permute(1, 2, 0).numpy()), 255), f"reproj. 0..{vmax:.2f} px")
    ]
    for n, r in renders.items():
        lab = result["labels"][n]
        row_rgb.append(label_tile(to8(r.rgb[0].permute(1, 2, 0).numpy()), lab))
        row_d.append(label_tile(colorize_depth(r.depth[0, 0].numpy(), lo, hi), f"depth {lo:.2f}..{hi:.2f}"))
        if maps.get(n):
            import cv2

            img = cv2.imread(str(maps[n][0]))[..., ::-1]
            row_e.append(label_tile(img, lab))
    rows = [row_rgb, row_d] + ([row_e] if len(row_e) > 1 else [])
    files.append(f"renders_{views}views.png")
    ve.save_png(out / files[1], tile_grid(rows))
    return files


def write_report(result: dict[str, Any], settings: BenchSettings, out: Path | None = None) -> Path:
    """Write the report folder of a :func:`~.suite.run_bench` result; returns the path of ``report.md``."""
    out = Path(out) if out is not None else settings.out
    out.mkdir(parents=True, exist_ok=True)
    # -- several scenes: each scene's own report in scenes/<label>, then the aggregate (bench/aggregate.py) --
    if result.get("multi_scene"):
        for label, res in result["_per_scene"].items():
            write_report(res, res["_settings"], out / "scenes" / label)
        text = scenes_markdown(result)
        (out / "report.md").write_text(text, encoding="utf-8")
        (out / "results.json").write_text(to_json(result), encoding="utf-8")
        (out / "index.html").write_text(_html(text), encoding="utf-8")
        return out / "report.md"
    # -- one scene --
    cfg = settings.base_config
    lines = [f"# bi-flowgs bench: {Path(settings.data).name}", ""]
    lines.append(
        f"Scene `{settings.data}`, views {settings.views}, seeds {settings.seeds}, "
        f"{cfg.total_iterations} iterations ({cfg.loop.iterations_initial} initial + {cfg.loop.rounds} x "
        f"{cfg.loop.iterations_per_round}), downscale {settings.downscale:g}, artefact level "
        f"{settings.degrade:g} for methods with families, device {settings.device}, "
        f"{result['machine']['torch_threads']} torch thread(s) on {result['machine']['cpus']} CPUs "
        f"({result['machine']['processor']}); wall time {result['seconds']:.0f} s. ms/step is wall time per "
        "step without restoration rounds and evaluations; on a shared machine it is inflated."
    )
    lines.append("")
    lines.append(
        "Geometry: sparse depth against the SfM points each test view observes (tracks), intersection of the "
        "valid points across all methods of a view setting and seed, nearest 85 % per view, pooled "
        f"(appendix C); Geo. Avg against **{result['baseline']}**. Spread: sample std over seeds "
        "(no ± with one seed). Methods on `oracle` use ground-truth frames (an upper bound, not a restorer)."
    )
    if result.get("lpips_unavailable"):
        lines.append(f"\nLPIPS n/a: {result['lpips_unavailable']}.")
    figures = []
    for views in settings.views:
        sc = result["scenes"][views]
        lines += [
            "",
            f"## {views} views",
            "",
            (
                f"Training views {sc['train_names']}; test views {sc['test_names']}; "
                f"{sc['width']}x{sc['height']} px."
            ),
            "",
        ]
        checks = result["identical"][views]
        ok = all(all(c.values()) for c in checks.values())
        lines.append(
            "Identical settings across methods (test views, real-view draws, trajectories, pseudo-view "
            f"draws, V2G pairs): {'**yes**' if ok else '**NO**: ' + str(checks)}."
        )
        lines.append("")
        table = {result["labels"][n]: row for n, row in result["table"][views].items()}
        columns = [*DEFAULT_COLUMNS, "reproj_mean", "num_points", "fscore_gaussians", "fscore_surface"]
        lines.append(ve.metrics_table(table, columns))
        if sc.get("fscore_reference"):
            lines += [sc["fscore_reference"], ""]
        if views in result["dense"]:
            dense = {result["labels"][n]: row for n, row in result["dense"][views].items()}
            caption = (
                "Dense depth against `depth_gt` (every valid pixel, no 85 % cut; Geo. Avg vs "
                f"{result['baseline']}):"
            )
            lines += [caption, "", ve.metrics_table(dense, [*ve.DEPTH_METRICS, "geo_avg"])]
        lines += ["### V2G vs the identical pipeline without V2G", "", _vs_table(result, views)]
        lines.append(
            "term share = V2G term / photometric loss per active step (mean); cap bound = fraction of active "
            "steps where the 0.9 x base-loss cap scaled the term down; mask cover = mean fraction of source "
            "pixels in the V2G mask; teacher EPE = DIS flow on the restored frames against the flow of the "
            "true depth (last round's clips, stride 1); student EPE = the final model's geometry-induced "
            "flow against the same ground truth (only for restorers with true depth)."
        )
        files = _figures(result, settings, views, out)
        figures += files
        lines += ["", *[f"![{f}]({f})" for f in files], ""]
    text = "\n".join(lines) + "\n"
    (out / "report.md").write_text(text, encoding="utf-8")
    (out / "results.json").write_text(to_json(result), encoding="utf-8")
    (out / "index.html").write_text(_html(text), encoding="utf-8")
    return out / "report.md"


def _html(markdown: str) -> str:
    """A static page of the report: headings, paragraphs, tables and images (a tiny Markdown subset)."""
    body, table = [], []

    def inline(s: str) -> str:
        s = html.escape(s)
        parts = s.split("**")
        s = "".join(f"<b>{p}</b>" if k % 2 else p for k, p in enumerate(parts))
        parts = s.split("`")
        return "".join(f"<code>{p}</code>" if k % 2 else p for k, p in enumerate(parts))

    def flush() -> None:
        if table:
            rows = [r for r in table if not set(r.replace("|", "").strip()) <= set("-: ")]
            cells = [[c.strip() for c in r.strip().strip("|").split("|")] for r in rows]
            out = ["<table>", "<tr>" + "".join(f"<th>{inline(c)}</th>" for c in cells[0]) + "</tr>"]
            out += ["<tr>" + "".join(f"<td>{inline(c)}</td>" for c in r) + "</tr>" for r in cells[1:]]
            body.append("\n".join(out + ["</table>"]))
            table.clear()

    for line in markdown.splitlines():
        if line.startswith("|"):
            table.append(line)
            continue
        flush()
        if line.startswith("#"):
            level = len(line) - len(line.lstrip("#"))
            body.append(f"<h{level}>{inline(line.lstrip('#').strip())}</h{level}>")
        elif line.startswith("!["):
            src = line[line.index("(") + 1 : line.rindex(")")]
            body.append(f'<p><img src="{html.escape(src)}" alt="{html.escape(src)}"></p>')
        elif line.strip():
            body.append(f"<p>{inline(line)}</p>")
    flush()
    style = (
        "body{font-family:sans-serif;max-width:1400px;margin:2em auto;padding:0 1em}table{border-collapse:"
        "collapse;font-size:13px;margin:1em 0}td,th{border:1px solid #ccc;padding:3px 6px;text-align:center}"
        "img{max-width:100%}"
    )
    return (
        "<!doctype html><html><head><meta charset='utf-8'><title>bi-flowgs bench</title>"
        f"<style>{style}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n"
    )
