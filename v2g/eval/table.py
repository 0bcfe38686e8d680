"""Markdown result tables in the paper's layout: one row per method, one column per metric.

A cell value may be a number, ``None`` (written ``n/a``: e.g. LPIPS without weights, never a made-up number),
or a ``(mean, spread)`` pair (written ``mean ± spread``, e.g. over seeds). Geo. Avg is stored as a fraction
and shown in percent with a sign. The best value of each column with a known direction is bold (ties: all
bold).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from typing import Any

from v2g.errors import ConfigError

__all__ = ["COLUMNS", "DEFAULT_COLUMNS", "format_cell", "metrics_table", "write_metrics_table"]

#: ``key: (header, higher_is_better or None, digits)``; unknown keys: their name, no direction, 4 digits.
COLUMNS: dict[str, tuple[str, bool | None, int]] = {
    "psnr": ("PSNR↑", True, 2),
    "ssim": ("SSIM↑", True, 3),
    "lpips": ("LPIPS↓", False, 3),
    "abs_rel": ("AbsRel↓", False, 4),
    "sq_rel": ("SqRel↓", False, 4),
    "rmse": ("RMSE↓", False, 4),
    "rmse_log": ("RMSE-log↓", False, 4),
    "median_rel": ("MedianRel↓", False, 4),
    "delta1": ("δ1↑", True, 4),
    "delta2": ("δ2↑", True, 4),
    "delta3": ("δ3↑", True, 4),
    "geo_avg": ("Geo. Avg↑", True, 1),
    "fscore": ("F-score↑", True, 4),
    "precision": ("Precision↑", True, 4),
    "recall": ("Recall↑", True, 4),
    "fscore_gaussians": ("F centres↑", True, 4),
    "fscore_surface": ("F surface↑", True, 4),
    "reproj_mean": ("Reproj. err (px)↓", False, 3),
    "ms_per_step": ("ms/step↓", False, 1),
    "num_points": ("points", None, 0),
}
#: The paper's column order.
DEFAULT_COLUMNS: tuple[str, ...] = (
    "psnr", "ssim", "lpips",
    "abs_rel", "sq_rel", "rmse", "rmse_log", "median_rel", "delta1", "delta2", "delta3",
    "geo_avg", "ms_per_step",
)  # fmt: skip


def _split(value: Any) -> tuple[float | None, float | None]:
    if value is None:
        return None, None
    if isinstance(value, (tuple, list)):
        if len(value) != 2:
            raise ConfigError(f"a table cell must be a number, None or (mean, spread), got {value!r}")
        return float(value[0]), float(value[1])
    return float(value), None


def format_cell(key: str, value: Any) -> str:
    """Format one cell.

    Args:
        key: the metric key (picks the digits, percent for ``geo_avg``).
        value: number, ``None`` or ``(mean, spread)``.

    Returns:
        The cell text (``n/a`` for ``None`` or NaN).

    Example:
        >>> format_cell("geo_avg", 0.1234), format_cell("psnr", (17.7, 0.05)), format_cell("lpips", None)
        ('+12.3 %', '17.70 ± 0.05', 'n/a')
    """
    mean, spread = _split(value)
    if mean is None or math.isnan(mean):
        return "n/a"
    digits = COLUMNS.get(key, (key, None, 4))[2]
    if key == "geo_avg":
        text = f"{100 * mean:+.{digits}f}"
        return text + (f" ± {100 * spread:.{digits}f} %" if spread is not None else " %")
    text = f"{mean:.{digits}f}"
    return text + (f" ± {spread:.{digits}f}" if spread is not None else "")


def metrics_table(
    results: Mapping[str, Mapping[str, Any]],
    columns: Sequence[str] | None = None,
    *,
    bold_best: bool = True,
    method_header: str = "Method",
) -> str:
    """A Markdown table of ``{method: {metric: value}}``.

    Args:
        results: rows in insertion order.
        columns: metric keys in order; default: the keys of :data:`DEFAULT_COLUMNS` present in any row, then
            the remaining numeric keys in first-seen order.
        bold_best: bold the best value of each column whose direction is known.
        method_header: header of the first column.

    Returns:
        The table text, ending with a newline. Missing metrics show as ``n/a``.

    Raises:
        ConfigError: ``results`` is empty.
    """
    if not results:
        raise ConfigError("metrics_table needs at least one method, got an empty mapping")
    if columns is None:
        present: list[str] = []
        for row in results.values():
            for k, v in row.items():
                if k not in present and (v is None or isinstance(v, (int, float, tuple, list))):
                    present.append(k)
        columns = [k for k in DEFAULT_COLUMNS if k in present] + [
            k for k in present if k not in DEFAULT_COLUMNS
        ]
    best: dict[str, float] = {}
    for key in columns:
        direction = COLUMNS.get(key, (key, None, 4))[1]
        means = [_split(row.get(key))[0] for row in results.values()]
        finite = [m for m in means if m is not None and math.isfinite(m)]
        if bold_best and direction is not None and len(finite) > 1:
            best[key] = max(finite) if direction else min(finite)
    headers = [method_header] + [COLUMNS.get(k, (k, None, 4))[0] for k in columns]
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join(["---"] + [":-:"] * len(columns)) + "|"]
    for name, row in results.items():
        cells = [str(name)]
        for key in columns:
            text = format_cell(key, row.get(key))
            mean = _split(row.get(key))[0]
            if key in best and mean is not None and mean == best[key]:
                text = f"**{text}**"
            cells.append(text)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_metrics_table(
    path: str | os.PathLike[str],
    results: Mapping[str, Mapping[str, Any]],
    columns: Sequence[str] | None = None,
    *,
    title: str | None = None,
    bold_best: bool = True,
) -> str:
    """Write :func:`metrics_table` to a Markdown file (parent folders created) and return the text.

    Args:
        path: output ``.md`` file.
        results: ``{method: {metric: value}}``.
        columns: as :func:`metrics_table`.
        title: optional ``# title`` line above the table.
        bold_best: as :func:`metrics_table`.

    Returns:
        The written text.
    """
    text = metrics_table(results, columns, bold_best=bold_best)
    if title:
        text = f"# {title}\n\n{text}"
    path = os.fspath(path)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(text)
    return text
