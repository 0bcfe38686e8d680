"""Fixtures of the pipeline tests: the tiny scene (32 x 24, 8 views; see ``helpers.py``), the same with 3 test
views, a tiny trained run, and one tiny bench (two seeds) shared by the bench tests."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
import torch

from .helpers import build_tiny_scene, tiny_config

SPLIT = {"train_3": ["v01.png", "v03.png", "v06.png"], "test": ["v00.png", "v04.png", "v07.png"]}


@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread() -> object:
    """The tiny problems here run fastest on one thread; oversubscribed intra-op threads on a shared 2-core machine
    made them ~30x slower. Module-scoped so that it also covers module-scoped fixtures; restored after each module,
    so other test folders are unaffected."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="session")
def tiny_scene_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_tiny_scene(tmp_path_factory.mktemp("pipeline") / "scene")


@pytest.fixture(scope="session")
def bench_scene(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = build_tiny_scene(tmp_path_factory.mktemp("bench") / "scene")
    (root / "split.json").write_text(json.dumps(SPLIT))
    return root


@pytest.fixture(scope="session")
def tiny_run(bench_scene: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    from v2g.reference_pipelines.cli import main

    out = tmp_path_factory.mktemp("run") / "run"
    assert (
        main(
            [
                "train",
                "--data",
                str(bench_scene),
                "--views",
                "3",
                "--out",
                str(out),
                "--restorer",
                "classical",
                "--iterations",
                "12",
                "--downscale",
                "1",
                "--quiet",
            ]
        )
        == 0
    )
    return out


@pytest.fixture(scope="session")
def tiny_bench(bench_scene: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    from v2g.reference_pipelines.bench.methods import expand_methods
    from v2g.reference_pipelines.bench.report import write_report
    from v2g.reference_pipelines.bench.suite import BenchSettings, run_bench

    out = tmp_path_factory.mktemp("report")
    settings = BenchSettings(
        data=bench_scene,
        out=out,
        methods=expand_methods(["pseudo:classical", "v2g:classical", "v2g:classical@lam=0.028@raw"]),
        views=[3],
        seeds=[0, 1],
        base_config=tiny_config(),
        downscale=1.0,
        eval_every=8,
        progress=None,
    )
    result = run_bench(settings)
    write_report(result, settings)
    return {"settings": settings, "result": result, "out": out}
