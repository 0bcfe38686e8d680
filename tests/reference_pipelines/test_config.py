"""PipelineConfig: JSON round trip, validation, schedule rescaling, the presets, the lambda_pseudo annealing."""

from __future__ import annotations

import itertools
import json
import math

import pytest
from v2g.reference_pipelines.config import (
    PAPER_MAX_GAUSSIANS,
    PRESETS,
    LoopConfig,
    OptimConfig,
    PipelineConfig,
    lambda_pseudo,
)

from v2g.errors import ConfigError


def test_json_round_trip_keeps_every_value() -> None:
    cfg = PipelineConfig(seed=7)
    cfg.loop.background = (1.0, 0.5, 0.0)
    cfg.loop.sky, cfg.loop.sky_size = True, (8, 32)
    cfg.densify.grad_threshold = 3e-4
    back = PipelineConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert back == cfg
    assert isinstance(back.loop.background, tuple) and isinstance(back.loop.sky_size, tuple)


def test_from_dict_rejects_unknown_keys() -> None:
    with pytest.raises(ConfigError, match="unknown key 'sed'"):
        PipelineConfig.from_dict({"sed": 1})
    with pytest.raises(ConfigError, match=r"unknown key\(s\) \['lr'\] in section 'optim'"):
        PipelineConfig.from_dict({"optim": {"lr": 1.0}})


@pytest.mark.parametrize(
    ("section", "name", "value", "match"),
    [
        ("init", "method", "sfm", "init.method 'sfm-train', 'sfm-all' or 'random', got 'sfm'"),
        ("init", "opacity", 1.0, r"init.opacity in \(0, 1\)"),
        ("optim", "sh_degree", 4, "optim.sh_degree 0, 1, 2 or 3"),
        ("loop", "clip_frames", 2, "loop.clip_frames >= 3"),
        ("loop", "background", (0.0, 2.0, 0.0), "loop.background three floats"),
        ("loop", "sky_size", (1, 64), r"loop.sky_size two integers >= 2 \(rows, columns\), got \(1, 64\)"),
        ("loop", "sky_size", (16,), "loop.sky_size two integers >= 2"),
        ("loop", "sky_lr", 0.0, "loop.sky_lr > 0"),
        ("loop", "sky_lr", float("nan"), "loop.sky_lr > 0"),
        ("densify", "split_factor", 1.0, "densify.split_factor > 1"),
    ],
)
def test_validate_names_the_bad_value(section: str, name: str, value: object, match: str) -> None:
    cfg = PipelineConfig()
    setattr(getattr(cfg, section), name, value)
    with pytest.raises(ConfigError, match=match):
        cfg.validate()


def test_set_total_iterations_keeps_proportions() -> None:
    cfg = PipelineConfig()
    base = PipelineConfig()
    cfg.set_total_iterations(base.total_iterations // 2)
    assert cfg.total_iterations == base.total_iterations // 2
    assert cfg.loop.iterations_per_round == round(base.loop.iterations_per_round / 2)
    assert cfg.densify.stop == round(base.densify.stop / 2)
    assert cfg.densify.every == round(base.densify.every / 2)
    assert cfg.densify.reset_every == round(base.densify.reset_every / 2)
    short = PipelineConfig()
    short.set_total_iterations(
        150
    )  # a tenth: growth every 10 steps at least, resets every 50 would never recover
    assert (short.densify.every, short.densify.reset_every, short.densify.stop) == (10, 0, 100)
    with pytest.raises(ConfigError, match="expected at least 3 iterations"):
        cfg.set_total_iterations(2)


def test_lambda_pseudo_cosine_from_start_to_end() -> None:
    loop = LoopConfig(rounds=1, iterations_per_round=101, lambda_pseudo_start=0.5, lambda_pseudo_end=0.1)
    last = 100
    assert lambda_pseudo(0, loop) == pytest.approx(0.5)
    assert lambda_pseudo(last, loop) == pytest.approx(0.1)
    assert lambda_pseudo(last // 2, loop) == pytest.approx(0.3)
    assert lambda_pseudo(10 * last, loop) == pytest.approx(0.1)
    values = [lambda_pseudo(t, loop) for t in range(last + 1)]
    assert all(a >= b for a, b in itertools.pairwise(values))
    assert math.isclose(values[25], 0.1 + 0.2 * (1 + math.cos(math.pi * 25 / last)))


def _leaves(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        out.update(_leaves(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
    return out


def test_cpu_preset_is_the_defaults() -> None:
    assert PipelineConfig.cpu() == PipelineConfig()
    assert PRESETS["cpu"].make() == PipelineConfig() and PRESETS["cpu"].downscale == 2.0
    assert PRESETS["cpu"].make() is not PRESETS["cpu"].make()  # a fresh, mutable config each time


def test_paper_preset_is_the_documented_gpu_setting() -> None:
    """The GPU column of docs/pipeline.md's defaults table, and nothing else changed."""
    paper, cpu = _leaves(PipelineConfig.paper().to_dict()), _leaves(PipelineConfig.cpu().to_dict())
    changed = {k: v for k, v in paper.items() if v != cpu[k]}
    assert changed == {
        "loop.iterations_initial": 7000,  # the paper's initial 3DGS steps
        "loop.iterations_per_round": 11_500,  # 7k + 2 x 11.5k = 3DGS's 30k
        "loop.clip_frames": 49,
        "loop.checkpoint_every": 1000,
        "optim.sh_degree_every": 1000,
        "densify.start": 500,
        "densify.stop": 15_000,
        "densify.every": 100,
        "densify.reset_every": 3000,
        "densify.max_gaussians": PAPER_MAX_GAUSSIANS,
        "init.max_points": PAPER_MAX_GAUSSIANS,
        "init.random_points": 100_000,
    }
    cfg = PipelineConfig.paper()
    assert cfg.total_iterations == 30_000 and cfg.loop.rounds == 2 and cfg.loop.clips_per_round == 2
    assert PRESETS["paper"].downscale == 1.0  # full resolution
    # the learning rates, thresholds and loss weights are the same in both presets
    assert cfg.optim == OptimConfig(sh_degree_every=1000)
    assert (cfg.densify.grad_threshold, cfg.densify.clone_scale, cfg.densify.prune_opacity) == (
        2e-4,
        0.01,
        0.005,
    )


def test_paper_preset_values_are_in_the_docs_table() -> None:
    """docs/pipeline.md's presets table states the same paper values."""
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[2] / "docs" / "pipeline.md").read_text()
    section = doc[doc.index("## Presets") :]
    section = section[: section.index("\n## ", 5)]
    for text in ("7000", "2 x 11500", "49", "500 / 15000 / 100", "3000", "6000000", "`--downscale 1`"):
        assert text in section, text


def test_invalid_field_names_the_value_and_from_dict_can_defer_the_check() -> None:
    cfg = PipelineConfig.from_dict({"densify": {"max_gaussians": 0}}, validate=False)
    assert cfg.invalid_field() == ("densify.max_gaussians", 0, ">= 1")
    with pytest.raises(ConfigError, match="densify.max_gaussians >= 1, got 0"):
        cfg.validate()
    with pytest.raises(ConfigError, match="densify.max_gaussians >= 1"):
        PipelineConfig.from_dict({"densify": {"max_gaussians": 0}})
    with pytest.raises(ConfigError, match="section 'loop' to be a mapping"):
        PipelineConfig.from_dict({"loop": 3})
    assert PipelineConfig().invalid_field() is None
