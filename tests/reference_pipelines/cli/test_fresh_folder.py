"""The README's main job started from working folders other than the repository (issue: fresh-machine path).

Both commands run as a newcomer would: the installed ``bi-flowgs`` script, from an empty folder and from one that holds
a folder named ``v2g`` (which, on ``sys.path``, would shadow the installed package as a namespace package).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from v2g.reference_pipelines.demo_scene.generate import ensure_demo_scene


def _bi_flowgs() -> list[str]:
    script = Path(sys.executable).with_name("bi-flowgs")
    if script.is_file():
        return [str(script)]
    found = shutil.which("bi-flowgs")
    if found is None:
        pytest.fail("the bi-flowgs console script is not installed: run `pip install -e .[test]` first")
    return [found]


def _run(argv: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    return subprocess.run(
        [*_bi_flowgs(), *argv], cwd=cwd, capture_output=True, text=True, env=env, timeout=600, check=False
    )


@pytest.mark.slow
@pytest.mark.parametrize("shadow", [False, True], ids=["empty-folder", "folder-with-v2g"])
def test_demo_runs_from_another_working_folder(tmp_path: Path, shadow: bool) -> None:
    if shadow:
        (tmp_path / "v2g").mkdir()
    # A small demo (one round of short clips at a quarter of the size): the working folder is what is tested.
    small = ["--iterations", "8", "--downscale", "4", "--loop.rounds", "1", "--loop.clip-frames", "5"]
    out = _run(["demo", *small, "--quiet", "--out", "runs"], tmp_path)
    assert out.returncode == 0, out.stderr[-3000:] + out.stdout[-3000:]
    assert "+V2G" in out.stdout and "baseline" in out.stdout
    runs = sorted(p for p in (tmp_path / "runs").iterdir() if p.is_dir())
    assert len(runs) == 2
    for run in runs:
        assert run.name != "v2g"  # no run folder is named after the package
        assert json.loads((run / "metrics.json").read_text())
    assert (tmp_path / "runs" / "comparison.png").stat().st_size > 0 and "side-by-side figure" in out.stdout


@pytest.mark.slow
def test_train_runs_from_a_folder_holding_v2g(tmp_path: Path) -> None:
    (tmp_path / "v2g").mkdir()
    data = ensure_demo_scene()
    out = _run(
        [
            "train",
            "--data",
            str(data),
            "--views",
            "3",
            "--out",
            "run",
            "--iterations",
            "6",
            "--quiet",
            "--threads",
            "1",
        ],
        tmp_path,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert (tmp_path / "run" / "metrics.json").is_file()
