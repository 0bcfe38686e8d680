"""``benchmarks/gate_precision.py`` on a tiny finished oracle run: its figures are consistent fractions, and with
the gates off it keeps exactly the teacher's confident pixels."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

import v2g
from v2g.errors import ConfigError

ROOT = Path(__file__).resolve().parents[3]
FRACTIONS = (
    "teacher_better_confident",
    "kept_share",
    "teacher_better_kept",
    "teacher_better_kept_weighted",
    "teacher_better_rejected",
    "sky_share_of_gated_weight",
)


def _script() -> ModuleType:
    spec = importlib.util.spec_from_file_location("gate_precision", ROOT / "benchmarks" / "gate_precision.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def oracle_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """3 views of a 40 x 30 orbit scene, two restoration rounds of the oracle with V2G (the last round's clips are
    in the checkpoint)."""
    from v2g.reference_pipelines.cli import main
    from v2g.reference_pipelines.demo_scene.scenes import generate_scene

    root = tmp_path_factory.mktemp("gate_precision")
    scene = generate_scene("orbit", root / "orbit", num_views=10, width=40, height=30, point_stride=4)
    out = root / "run"
    argv = ["train", "--data", str(scene), "--views", "3", "--out", str(out), "--restorer", "oracle"]
    argv += ["--iterations", "24", "--downscale", "1", "--quiet", "--loop.iterations-initial", "12"]
    argv += ["--loop.rounds", "2", "--loop.iterations-per-round", "6", "--loop.clip-frames", "5"]
    argv += ["--loop.clips-per-round", "1"]
    assert main(argv) == 0
    return out


@pytest.fixture(scope="module")
def figures(oracle_run: Path) -> dict[str, Any]:
    script = _script()
    return {
        "default": script.gate_precision(oracle_run),
        "ungated": script.gate_precision(oracle_run, v2g.V2GConfig.ungated()),
    }


@pytest.mark.slow
def test_figures_are_fractions_and_kept_plus_rejected_is_confident(figures: dict[str, Any]) -> None:
    out = figures["default"]
    for key in FRACTIONS:
        assert math.isnan(out[key]) or 0.0 <= out[key] <= 1.0, (key, out[key])
    assert 0.0 < out["kept_share"] < 1.0  # the default gates reject some confident pixels on this run
    # the confident pixels are split into kept and rejected: the teacher-better share is their mixture
    mixed = out["kept_share"] * out["teacher_better_kept"]
    mixed += (1 - out["kept_share"]) * out["teacher_better_rejected"]
    assert mixed == pytest.approx(out["teacher_better_confident"], abs=1e-9)


@pytest.mark.slow
def test_without_gates_everything_confident_is_kept(figures: dict[str, Any]) -> None:
    out, default = figures["ungated"], figures["default"]
    assert out["kept_share"] == pytest.approx(1.0)
    assert math.isnan(out["teacher_better_rejected"])
    assert out["teacher_better_kept"] == pytest.approx(out["teacher_better_confident"], abs=1e-12)
    # the confident set does not depend on the gates
    assert out["teacher_better_confident"] == pytest.approx(default["teacher_better_confident"], abs=1e-12)


@pytest.mark.slow
def test_cli_prints_the_machine_the_gates_and_every_figure(
    oracle_run: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    script = _script()
    assert script.main([str(oracle_run), "--v2g", "arbitration_margin=0.005"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("machine:")
    assert lines[1] == "gates: V2GConfig()@arbitration_margin=0.005"
    assert {line.split()[0] for line in lines[3:]} == {
        *FRACTIONS,
        "sky_teacher_epe_at_infinity",
        "sky_geometry_epe_at_infinity",
    }
    with pytest.raises(ConfigError, match="arbitration_relative_margin"):
        script.main([str(oracle_run), "--v2g", "@arbitration_relative_margin=0.7"])
