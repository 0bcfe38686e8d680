"""``render`` and ``eval`` without ``--data``: the scene folder comes from the run's config.json."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from v2g.reference_pipelines.cli import main


def test_render_and_eval_read_the_scene_from_config_json(tiny_run: Path, tmp_path: Path) -> None:
    saved = json.loads((tiny_run / "config.json").read_text())
    assert main(["render", "--run", str(tiny_run), "--out", str(tmp_path / "r"), "--frames", "0"]) == 0
    assert len(list((tmp_path / "r" / "rgb").glob("*.png"))) == len(saved["run"]["test_names"])
    assert main(["eval", "--run", str(tiny_run), "--out", str(tmp_path / "e")]) == 0
    metrics = json.loads((tmp_path / "e" / "metrics.json").read_text())
    assert metrics["data"] == saved["run"]["data"] and metrics["test_views"] == saved["run"]["test_names"]


def test_a_run_that_records_no_scene_needs_data(
    tiny_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import shutil

    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    config = json.loads((run / "config.json").read_text())
    del config["run"]["data"]
    (run / "config.json").write_text(json.dumps(config))
    assert main(["render", "--run", str(run), "--out", str(tmp_path / "r")]) == 2
    assert "records no scene folder; pass --data DIR" in capsys.readouterr().err
