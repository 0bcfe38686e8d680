"""The tensorboard event files hold the run's scalars (read back with tensorboard's EventAccumulator)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from v2g.reference_pipelines.loop.tensorboard import ScalarLog

event_accumulator = pytest.importorskip("tensorboard.backend.event_processing.event_accumulator")


def _scalars(folder: Path) -> dict[str, list[tuple[int, float]]]:
    acc = event_accumulator.EventAccumulator(str(folder))
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def test_scalar_log_writes_train_v2g_and_test_scalars(tmp_path: Path) -> None:
    log = ScalarLog(tmp_path)
    log.train({"step": 0, "loss": 0.5, "base_loss": 0.4, "psnr": 12.0, "gaussians": 100})
    log.train(
        {
            "step": 10,
            "loss": 0.25,
            "base_loss": 0.2,
            "psnr": 14.0,
            "gaussians": 120,
            "v2g": {"raw_loss": 0.3, "weight": 0.01, "skipped": "no clips", "reused_render": True},
        }
    )
    log.test(10, {"psnr": 15.5, "ssim": 0.5, "depth_abs_rel": 0.125, "views": 3.0})
    log.close()
    s = _scalars(tmp_path)
    assert s["train/loss"] == [(0, 0.5), (10, 0.25)] and s["train/gaussians"] == [(0, 100.0), (10, 120.0)]
    assert s["v2g/raw_loss"] == [(10, pytest.approx(0.3))] and s["v2g/weight"] == [(10, pytest.approx(0.01))]
    assert "v2g/reused_render" not in s and "v2g/skipped" not in s  # flags and strings are not scalars
    assert s["test/psnr"] == [(10, 15.5)] and s["test/abs_rel"] == [(10, 0.125)] and "test/coverage" not in s


def test_trained_run_has_event_file_with_the_logged_scalars(tiny_run: Path) -> None:
    """``train`` scores the test views at the evaluation points; the event file agrees with log.jsonl."""
    records = [json.loads(ln) for ln in (tiny_run / "log.jsonl").read_text().splitlines()]
    evals = [r for r in records if r.get("event") == "eval"]
    steps = [r for r in records if "loss" in r]
    assert evals and steps
    s = _scalars(tiny_run)
    assert [st for st, _ in s["test/psnr"]] == [r["step"] for r in evals]
    assert [v for _, v in s["test/psnr"]] == pytest.approx([r["psnr"] for r in evals])
    assert [v for _, v in s["test/abs_rel"]] == pytest.approx([r["depth_abs_rel"] for r in evals])
    assert [v for _, v in s["train/loss"]] == pytest.approx([r["loss"] for r in steps])
    assert evals[-1]["step"] == 12  # the end of training is an evaluation point
