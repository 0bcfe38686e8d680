"""The bench report: headline, V2G's statistics and the hint, reasons for n/a, signed deltas, the timing verdict,
figures and playable clips, HTML through markdown-it-py."""

from __future__ import annotations

import re
from pathlib import Path
from types import SimpleNamespace
from typing import Any

from v2g.reference_pipelines.bench.methods import expand_methods
from v2g.reference_pipelines.bench.report import _headline, _html, _timing_note, _v2g_stats_section
from v2g.reference_pipelines.viz.video import read_video


def test_report_says_what_v2g_did(tiny_bench: dict[str, Any]) -> None:
    out: Path = tiny_bench["out"]
    text = (out / "report.md").read_text()
    assert re.search(
        r"\*\*Headline, 3 views:\*\* V2G \(`v2g:classical[^`]*`\) \(best of 2 V2G methods\) (did not )?"
        r"improved? depth against the identical pipeline without it \(`pseudo:classical`\): Geo\. Avg "
        r"[+-]\d",
        text,
    ), text[:800]
    assert text.index("**Headline, 3 views:**") < text.index("## 3 views")  # right under the title
    # the V2G vs no-V2G table: ΔPSNR and ΔSSIM carry their sign
    row = next(
        ln for ln in text.splitlines() if ln.startswith("| v2g:classical |") and "pseudo:classical" in ln
    )
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert re.fullmatch(r"[+-]\d+\.\d{2}( ± \d+\.\d{2})?", cells[4]) and re.fullmatch(
        r"[+-]\d\.\d{4}.*", cells[5]
    )
    assert "### V2G's statistics" in text and "not run" not in text  # both counterparts were run: no hint
    assert (
        "Why n/a:" in text and "- LPIPS n/a: " in text and "V2G statistics n/a for `pseudo:classical`" in text
    )
    assert re.search(r"ms/step (comparable|\*\*not comparable\*\*).*1-minute load average", text)
    for f in ("curves_3views.png", "renders_3views.png", "flow_mask_3views.png"):
        assert f"![{f}]({f})" in text and (out / f).stat().st_size > 0


def test_index_html_embeds_playable_clips(tiny_bench: dict[str, Any]) -> None:
    out: Path = tiny_bench["out"]
    page = (out / "index.html").read_text()
    assert "<table>" in page and "<em>No V2G" not in page and "_No V2G" not in page
    assert '<img src="flow_mask_3views.png"' in page
    srcs = re.findall(r'<video controls loop muted playsinline src="([^"]+)"', page)
    assert len(srcs) == 2 * 3  # rendered + restored clip of each of the three methods (all have rounds)
    frames, meta = read_video(out / srcs[0])
    assert "h264" in meta["codec"] and len(frames) > 1


def _v2g_only() -> tuple[SimpleNamespace, dict[str, Any]]:
    """A bench of two V2G methods and no ``pseudo:`` counterpart (the report functions read only these keys)."""
    specs = expand_methods(["v2g:classical", "v2g:classical@lam=0.028@raw"])
    names = [m.name for m in specs]
    result = {
        "methods": names,
        "labels": {m.name: m.label for m in specs},
        "baseline": names[0],
        "vs_no_v2g": {3: {}},
        "teacher": {3: {}},
        "table": {3: {n: {"psnr": 20.0, "geo_avg": 0.0} for n in names}},
        "v2g_stats": {3: {n: {"active": (24.0, 0.0), "mean_share": (0.101, 0.002)} for n in names}},
        "machine": {"torch_threads": 1, "cpus": 2},
    }
    return SimpleNamespace(methods=specs, seeds=[0, 1]), result


def test_hint_when_the_counterpart_is_missing() -> None:
    """With V2G only (no ``pseudo:``), V2G's statistics are still shown, with the method to add (named once)."""
    settings, res = _v2g_only()
    stats = _v2g_stats_section(res, settings, 3)  # type: ignore[arg-type]
    assert "| v2g:classical | not run | 24 ± 0 | 0.101 ± 0.002 |" in stats
    assert "_Hint:_ add `pseudo:classical` to `--methods`" in stats
    assert "add `pseudo:classical` to `--methods`" in _headline(res, settings, 3)  # type: ignore[arg-type]


def test_timing_note_flags_a_busy_machine() -> None:
    settings, result = _v2g_only()
    busy = {**result, "runs": {"3/0/a": {"load": [0.1, 4.0]}}}
    idle = {**result, "runs": {"3/0/a": {"load": [0.1, 0.2]}}}
    unknown = {**result, "runs": {"3/0/a": {}}}
    assert "**not comparable**" in _timing_note(busy, settings, 3)  # type: ignore[arg-type]
    assert "ms/step comparable" in _timing_note(idle, settings, 3)  # type: ignore[arg-type]
    assert "not verified comparable" in _timing_note(unknown, settings, 3)  # type: ignore[arg-type]


def test_markdown_through_markdown_it() -> None:
    page = _html(
        '# T\n\n_italic_ and **bold** `code`\n\n| a | b |\n|---|:-:|\n| 1 | 2 |\n\n<video src="x.mp4"></video>\n'
    )
    assert "<h1>T</h1>" in page and "<em>italic</em>" in page and "<strong>bold</strong>" in page
    assert (
        "<code>code</code>" in page and "<table>" in page and "<td" in page and '<video src="x.mp4">' in page
    )


def test_confident_columns_need_the_same_teacher_rule() -> None:
    from v2g.reference_pipelines.bench.report import _confident_columns

    base = {
        "teacher_rule": (2.0, 0.0),
        "confident_fraction": (0.5, 0.01),
        "confident_teacher_epe": (1.0, 0.1),
        "confident_student_epe": (2.0, 0.2),
        "confident_teacher_better": (0.75, 0.05),
        "kept_fraction": (0.2, 0.0),
        "kept_teacher_better": (0.9, 0.0),
    }
    assert _confident_columns({"teacher_rule": (2.0, 0.0)}, base) == [
        "0.50 ± 0.01",
        "1.00 ± 0.10 / 2.00 ± 0.20",
        "0.75 ± 0.05",
        "0.20 ± 0.00",
        "0.90 ± 0.00",
    ]
    # a baseline whose diagnostics came from an older teacher (or none): not comparable
    assert (
        _confident_columns({"teacher_rule": (2.0, 0.0)}, {**base, "teacher_rule": (1.0, 0.0)}) == ["n/a"] * 5
    )
    assert _confident_columns({"teacher_rule": (2.0, 0.0)}, {"confident_fraction": 0.5}) == ["n/a"] * 5
