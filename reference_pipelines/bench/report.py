"""The bench report folder: Markdown tables, PNG figures, ``results.json`` and a static ``index.html``.

Files (``V`` = training views):

- ``report.md`` / ``index.html`` (converted with markdown-it-py): settings, a headline sentence per view setting,
  the identical-settings checks, whether ms/step is comparable (the load average around every run), the
  paper-style table per view setting (PSNR, SSIM, LPIPS, eight sparse-depth metrics, Geo. Avg vs the named baseline, ms/step; mean ±
  sample std over seeds), the dense-depth table where the scene has ``depth_gt``, V2G vs no-V2G per restorer /
  artefact family / lambda (Geo. Avg, PSNR and SSIM differences, ms/step of both, the term's share of the
  loss, how often the cap bound, mask coverage, teacher and student flow errors against ground-truth flow);
  V2G's statistics for every V2G method (with the method to add when its no-V2G counterpart is missing), the
  reason for every n/a, and the last round's rendered and restored clips as playable H.264 video;
- ``curves_Vviews.png``: test PSNR and AbsRel (own valid SfM points) over iterations, mean over seeds (matplotlib);
- ``renders_Vviews.png``: ground truth and every method side by side (first seed): RGB and depth of the first
  test view (one depth colour range), and the reprojection-error map of the first pair (one colour scale), every
  map with its colour bar;
- ``flow_mask_Vviews.png``: one V2G pair after training (first V2G method, first seed): its frames, teacher flow,
  student (geometry-induced) flow, their end-point error inside the mask, and the V2G mask (:mod:`.pair_figure`);
- ``reprojection/Vviews/``: the heat maps of every method and pair, one colour scale for all of them;
- ``results.json``: every figure, per-seed results and fingerprints.
"""

from __future__ import annotations

import html
import math
import os
from pathlib import Path
from typing import Any

import v2g.eval as ve
from v2g.eval.table import COLUMNS, DEFAULT_COLUMNS

from ..evaluate import write_reprojection_maps
from ..evaluate.methods import slug
from ..files import atomic_write_text
from ..viz.curves import Chart, write_line_charts
from ..viz.flow import write_flow_mask_figure
from ..viz.grid import Panel, write_panel_grid
from ..viz.maps import DEPTH_CMAP, depth_range
from .aggregate import scenes_markdown
from .suite import BenchSettings, to_json

__all__ = ["write_report"]


def _fmt(v: Any, digits: int = 3, pct: bool = False, signed: bool = False) -> str:
    """``mean ± std`` (or a plain value) with ``digits`` decimals; ``pct``: as a signed percentage; ``signed``: a
    difference with its sign; None and NaN: ``n/a`` (the report states why below each table)."""
    if v is None:
        return "n/a"
    mean, spread = v if isinstance(v, (tuple, list)) else (v, None)
    if mean is None or (isinstance(mean, float) and math.isnan(mean)):
        return "n/a"
    scale = 100.0 if pct else 1.0
    text = f"{scale * mean:+.{digits}f}" if pct or signed else f"{mean:.{digits}f}"
    if spread is not None:
        text += f" ± {scale * spread:.{digits}f}"
    return text + (" %" if pct else "")


def _confident_columns(t: dict[str, Any], tb: dict[str, Any]) -> list[str]:
    """The confident-pixel columns from the run without V2G, n/a where its diagnostics used another teacher rule
    than the V2G run (a cached run of an older teacher)."""
    rule, base_rule = (_mean(x.get("teacher_rule")) for x in (t, tb))
    if rule is None or base_rule is None or rule != base_rule:
        return ["n/a"] * 5
    return [
        _fmt(tb.get("confident_fraction"), 2),
        f"{_fmt(tb.get('confident_teacher_epe'), 2)} / {_fmt(tb.get('confident_student_epe'), 2)}",
        _fmt(tb.get("confident_teacher_better"), 2),
        _fmt(tb.get("kept_fraction"), 2),
        _fmt(tb.get("kept_teacher_better"), 2),
    ]


def _md_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] + [":-:"] * (len(header) - 1)) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def _vs_table(result: dict[str, Any], views: int) -> str:
    vs = result["vs_no_v2g"][views]
    if not vs:
        return "_No V2G method with its no-V2G counterpart was run_ (see the hint under V2G's statistics).\n"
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
        "teacher confident",
        "EPE px where confident: teacher / no V2G",
        "teacher better there",
        "gates keep",
        "teacher better where kept",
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
                _fmt(r["d_psnr"], 2, signed=True),
                _fmt(r["d_ssim"], 4, signed=True),
                _fmt(r["ms_per_step"], 0),
                _fmt(r["ms_per_step_base"], 0),
                _fmt(s.get("mean_share"), 3),
                _fmt(s.get("cap_bind_rate"), 2),
                _fmt(s.get("mean_valid_fraction"), 2),
                _fmt(t.get("teacher_epe"), 2),
                _fmt(t.get("student_epe"), 2),
                _fmt(tb.get("student_epe"), 2),
                *_confident_columns(t, tb),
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


def _mean(v: Any) -> float | None:
    """The mean of a table cell (a value or ``(mean, std)``); None when missing or NaN."""
    m = v[0] if isinstance(v, (tuple, list)) else v
    return None if m is None or (isinstance(m, float) and math.isnan(m)) else float(m)


def _headline(result: dict[str, Any], settings: BenchSettings, views: int) -> str:
    """One sentence: what V2G did at ``views`` views (against its counterpart when run, else the baseline)."""
    seeds = len(settings.seeds)
    over = f"mean over {seeds} seeds" if seeds > 1 else "one seed"
    vs = result["vs_no_v2g"][views]
    if vs:
        best = max(vs, key=lambda n: _mean(vs[n]["geo_avg"]) or -math.inf)
        r = vs[best]
        g = _mean(r["geo_avg"])
        verdict = "improved" if g is not None and g > 0 else "did not improve"
        more = f" (best of {len(vs)} V2G methods)" if len(vs) > 1 else ""
        return (
            f"**Headline, {views} views:** V2G (`{result['labels'][best]}`){more} {verdict} depth against the "
            f"identical pipeline without it (`{r['baseline']}`): Geo. Avg {_fmt(r['geo_avg'], 1, True)}, "
            f"PSNR {_fmt(r['d_psnr'], 2, signed=True)} dB, SSIM {_fmt(r['d_ssim'], 4, signed=True)} ({over})."
        )
    table, base = result["table"][views], result["baseline"]
    v2g_methods = [m for m in settings.methods if m.kind == "v2g"]
    if v2g_methods:
        m = v2g_methods[0]
        row = table[m.name]
        missing = m.counterpart()
        return (
            f"**Headline, {views} views:** `{m.label}` reaches PSNR {_fmt(row.get('psnr'), 2)} dB and depth "
            f"Geo. Avg {_fmt(row.get('geo_avg'), 1, True)} against `{base}` ({over}); V2G's own effect is not "
            f"measured: add `{missing.name if missing else 'pseudo:RESTORER'}` to `--methods` for the identical "
            "pipeline without V2G."
        )
    best = max(table, key=lambda n: _mean(table[n].get("psnr")) or -math.inf)
    return (
        f"**Headline, {views} views:** no V2G method was run; the best PSNR is `{result['labels'][best]}` "
        f"({_fmt(table[best].get('psnr'), 2)} dB, {over})."
    )


def _v2g_stats_section(result: dict[str, Any], settings: BenchSettings, views: int) -> str:
    """V2G's statistics for every V2G method, whether or not its counterpart ran, with the hint when it did not."""
    stats, teach = result["v2g_stats"][views], result["teacher"][views]
    run = set(result["methods"])
    v2g_methods = [m for m in settings.methods if m.kind == "v2g"]
    if not v2g_methods:
        return "_No V2G method was run: add e.g. `v2g:oracle` and `pseudo:oracle` to `--methods`._\n"
    header = [
        "V2G method",
        "no-V2G counterpart",
        "active steps",
        "term share",
        "cap bound",
        "mask cover",
        "raw loss",
        "final weight",
        "R",
        "cover: teacher / geometry / edge band / arbitration / at infinity",
        "residual: teacher / geometry",
        "teacher EPE px",
        "student EPE px",
    ]
    rows, hints = [], []
    for m in v2g_methods:
        c = m.counterpart()
        has = c is not None and c.name in run
        if not has and c is not None and f"`{c.name}`" not in hints:
            hints.append(f"`{c.name}`")
        st, t = stats.get(m.name, {}), teach.get(m.name, {})
        rows.append(
            [
                m.label,
                f"`{c.name}`" if has and c else "not run",
                _fmt(st.get("active"), 0),
                _fmt(st.get("mean_share"), 3),
                _fmt(st.get("cap_bind_rate"), 2),
                _fmt(st.get("mean_valid_fraction"), 2),
                _fmt(st.get("mean_raw_loss"), 4),
                _fmt(st.get("final_weight"), 4),
                _fmt(st.get("mean_reliability"), 2),
                " / ".join(
                    _fmt(st.get(f"mean_{k}_coverage"), 2)
                    for k in ("teacher", "geometry", "edge", "arbitration", "infinity")
                ),
                f"{_fmt(st.get('mean_residual_teacher'), 3)} / {_fmt(st.get('mean_residual_geometry'), 3)}",
                _fmt(t.get("teacher_epe"), 2),
                _fmt(t.get("student_epe"), 2),
            ]
        )
    text = _md_table(header, rows)
    if hints:
        text += (
            f"\n_Hint:_ add {', '.join(hints)} to `--methods`: the identical pipeline without V2G (same seeds, "
            "trajectories and view draws), so the table above can isolate V2G's effect.\n"
        )
    return text


def _na_notes(result: dict[str, Any], settings: BenchSettings, views: int) -> list[str]:
    """Why each n/a of this view setting's tables is n/a."""
    notes = []
    if result.get("lpips_unavailable"):
        notes.append(f"LPIPS n/a: {result['lpips_unavailable']}.")
    reasons: dict[str, set[str]] = {}
    metrics = result["per_seed"][f"{views}/{settings.seeds[0]}"]["metrics"]
    ref = result["scenes"][views].get("fscore_reference") or ""
    for n in result["methods"]:
        f = metrics[n].get("fscore") or {}
        for kind, label in (("gaussians", "F gauss."), ("surface", "F surface")):
            cell = f.get(kind) or {}
            if "fscore" in cell:
                continue
            why = cell.get("unavailable") or (
                ref.removeprefix("F-scores n/a: ").rstrip(".")
                if "n/a" in ref
                else "no F-score reference for this run"
            )
            reasons.setdefault(f"{label} n/a", set()).add(why)
    notes += [f"{k}: {'; '.join(sorted(v))}." for k, v in reasons.items()]
    if views not in result["dense"]:
        notes.append(
            "Geo. Avg dense n/a: the scene has no `depth_gt/` (dense depth needs ground-truth depth)."
        )
    no_teacher = [result["labels"][n] for n in result["methods"] if n not in result["teacher"][views]]
    if no_teacher:
        notes.append(
            "teacher / student EPE n/a for " + ", ".join(f"`{x}`" for x in no_teacher) + ": ground-truth "
            "flow needs a restorer that knows the true depth (`oracle`), and `3dgs` has no clips."
        )
    no_stats = [result["labels"][n] for n in result["methods"] if n not in result["v2g_stats"][views]]
    if no_stats:
        notes.append(
            "V2G statistics n/a for " + ", ".join(f"`{x}`" for x in no_stats) + ": V2G is off there."
        )
    return notes


def _timing_note(result: dict[str, Any], settings: BenchSettings, views: int) -> str:
    """Whether ms/step compares across methods: every run on an otherwise idle machine, by its load average."""
    loads = [x for key, r in result["runs"].items() if key.startswith(f"{views}/") for x in r.get("load", [])]
    threads = result["machine"]["torch_threads"]
    if not loads or any(math.isnan(x) for x in loads):
        return (
            "ms/step: **not verified comparable** (no load average recorded around the runs): compare it only "
            "between runs measured together on an idle machine."
        )
    lo, hi = min(loads), max(loads)
    idle = hi <= threads + 0.5  # the bench's own threads, plus half a core of background
    verdict = (
        "comparable: every run saw an otherwise idle machine"
        if idle
        else "**not comparable**: other processes shared the machine during some runs"
    )
    return (
        f"ms/step {verdict} (1-minute load average {lo:.1f} .. {hi:.1f} before / after the runs, "
        f"{threads} torch thread(s), {result['machine']['cpus']} CPUs)."
    )


def _clips_html(result: dict[str, Any], settings: BenchSettings, views: int, out: Path) -> list[str]:
    """``<video>`` tags (H.264, playable in browsers) for the last round's first clip of each method, first seed."""
    tags = []
    seed = settings.seeds[0]
    for n in result["methods"]:
        clips = settings.out / "runs" / f"{views}views" / f"seed{seed}" / slug(n) / "clips"
        restored = sorted(clips.glob("*_restored.mp4")) if clips.is_dir() else []
        if not restored:
            continue
        last = restored[-1].name.split("c")[0]  # "r{round}"
        pair = [clips / f"{last}c0_rendered.mp4", clips / f"{last}c0_restored.mp4"]
        for clip, what in zip(pair, ("rendered", "restored")):
            if clip.is_file():
                src = html.escape(Path(os.path.relpath(clip, out)).as_posix())
                tags.append(
                    f'<figure><video controls loop muted playsinline src="{src}"></video><figcaption>'
                    f"{html.escape(result['labels'][n])}: {what} clip {last}c0</figcaption></figure>"
                )
    if not tags:
        return []
    return ['<div class="clips">', *tags, "</div>"]


def _figures(result: dict[str, Any], settings: BenchSettings, views: int, out: Path) -> list[str]:
    names = result["methods"]
    labels = result["labels"]
    curves = result["curves"][views]
    files = [f"curves_{views}views.png", f"renders_{views}views.png"]
    write_line_charts(
        out / files[0],
        [
            Chart(
                {labels[n]: [(c[0], c[1]) for c in curves[n]] for n in names},
                f"test PSNR, {views} views",
                "iteration",
                "PSNR dB",
            ),
            Chart(
                {labels[n]: [(c[0], c[2]) for c in curves[n]] for n in names},
                f"test AbsRel (own SfM points), {views} views",
                "iteration",
                "AbsRel",
            ),
        ],
    )
    ev = result["_eval_scenes"][views]
    seed = settings.seeds[0]
    renders = {n: result["_runs"][(views, seed, n)].renders for n in names}
    vmax, maps = write_reprojection_maps(renders, ev, out / "reprojection" / f"{views}views")
    result.setdefault("reproj_vmax", {})[views] = vmax
    gt_d = ev.depth_gt[0, 0] if ev.depth_gt is not None else None
    lo, hi = depth_range(*[r.depth[0, 0] for r in renders.values()], *([gt_d] if gt_d is not None else []))
    bar = "depth (dataset units)"
    row_rgb: list[Panel | None] = [Panel(ev.images[0], "ground truth")]
    row_rgb += [Panel(r.rgb[0], labels[n]) for n, r in renders.items()]
    row_d: list[Panel | None] = [
        Panel(gt_d, "depth_gt", DEPTH_CMAP, lo, hi, bar) if gt_d is not None else None
    ]
    row_d += [Panel(r.depth[0, 0], f"{labels[n]} depth", DEPTH_CMAP, lo, hi, bar) for n, r in renders.items()]
    rows = [row_rgb, row_d]
    if any(maps.get(n) for n in names):
        import cv2

        row_e: list[Panel | None] = [None]
        for n in names:
            bgr = cv2.imread(str(maps[n][0])) if maps.get(n) else None  # the heat map: turbo on 0 .. vmax
            row_e.append(
                None
                if bgr is None
                else Panel(
                    bgr[..., ::-1] / 255.0,
                    f"{labels[n]} reprojection",
                    "turbo",
                    0.0,
                    vmax,
                    "reprojection error px",
                    precoloured=True,
                )
            )
        rows.append(row_e)
    write_panel_grid(
        out / files[1],
        rows,
        row_labels=["RGB", "depth", "reprojection"],
        suptitle=f"first test view ({ev.names[0]}), seed {seed}",
    )
    with_pair = [n for n in names if result["_runs"][(views, seed, n)].pair]
    if with_pair:
        p = result["_runs"][(views, seed, with_pair[0])].pair
        files.append(f"flow_mask_{views}views.png")
        write_flow_mask_figure(
            out / files[-1],
            p["teacher"],
            p["student"],
            p["mask"],
            source=p["source"],
            target=p["target"],
            title=f"{labels[with_pair[0]]}: clip {p['clip']}, frames 0 -> 1 after training (seed {seed})",
        )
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
        "step without restoration rounds and evaluations; on a shared machine it is inflated (each view setting "
        "says whether its runs saw an idle machine)."
    )
    lines.append("")
    lines.append(
        "Geometry: sparse depth against the SfM points each test view observes (tracks), intersection of the "
        "valid points across all methods of a view setting and seed, nearest 85 % per view, pooled "
        f"(appendix C); Geo. Avg against **{result['baseline']}**. Spread: sample std over seeds "
        "(no ± with one seed). Methods on `oracle` use ground-truth frames (an upper bound, not a restorer)."
    )
    headlines = [_headline(result, settings, v) for v in settings.views]
    lines[2:2] = [*headlines, ""]  # right under the title: what V2G did, per view setting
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
        lines += ["", _timing_note(result, settings, views), ""]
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
        lines += ["### V2G's statistics", "", _v2g_stats_section(result, settings, views)]
        lines.append(
            "term share = V2G term / photometric loss per active step (mean); cap bound = fraction of active "
            "steps where the 0.9 x base-loss cap scaled the term down; mask cover = mean fraction of source "
            "pixels in the V2G mask; teacher EPE = DIS flow on the restored frames against the flow of the "
            "true depth (last round's clips, stride 1); student EPE = the final model's geometry-induced "
            "flow against the same ground truth (only for restorers with true depth); R = the trust gates' "
            "mean reliability (share of the confident teacher mass they keep), cover = the mean fraction of "
            "the image in the teacher's mask, the geometry's validity mask and the depth-edge band, and the "
            "fraction of the confident pixels the teacher wins by the arbitration margin; residual = mean "
            "photometric residual of the teacher's and the geometry's warp there (n/a with the gates off); "
            "teacher confident = "
            "fraction of those pixels in the teacher's validity mask M^T (cycle check, confidence), where the "
            "two EPEs are given again for the teacher and the geometry of the pipeline without V2G, and teacher "
            "better = the fraction of them where the teacher is the closer one (what the gates can find); gates "
            "keep = the share of them the default trust gates keep (evaluated once, with that final geometry), "
            "and teacher better where kept = the gates' precision (weighted by the gated weight)."
        )
        notes = _na_notes(result, settings, views)
        if notes:
            lines += ["", "Why n/a:", "", *[f"- {n}" for n in notes]]
        files = _figures(result, settings, views, out)
        figures += files
        lines += ["", *[f"![{f}]({f})" for f in files], ""]
        clips = _clips_html(result, settings, views, out)
        if clips:
            lines += ["### Clips of the last round (first seed)", "", *clips, ""]
    text = "\n".join(lines) + "\n"
    atomic_write_text(out / "report.md", text)
    atomic_write_text(out / "results.json", to_json(result))
    atomic_write_text(out / "index.html", _html(text))
    return out / "report.md"


def _html(markdown: str) -> str:
    """The static page of the report: the Markdown through markdown-it-py (CommonMark plus tables; the ``<video>``
    blocks pass through as HTML)."""
    from markdown_it import MarkdownIt

    body = MarkdownIt("commonmark", {"html": True}).enable("table").render(markdown)
    style = (
        "body{font-family:sans-serif;max-width:1400px;margin:2em auto;padding:0 1em}table{border-collapse:"
        "collapse;font-size:13px;margin:1em 0}td,th{border:1px solid #ccc;padding:3px 6px;text-align:center}"
        "img{max-width:100%}.clips{display:flex;flex-wrap:wrap;gap:1em}.clips figure{margin:0}"
        ".clips video{width:320px;image-rendering:pixelated}figcaption{font-size:12px}"
    )
    return (
        "<!doctype html><html><head><meta charset='utf-8'><title>bi-flowgs bench</title>"
        f"<style>{style}</style></head><body>\n" + body + "</body></html>\n"
    )
