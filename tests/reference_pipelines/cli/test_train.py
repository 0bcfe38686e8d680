"""``bi-flowgs train`` with configuration options end to end: nothing is written before validation, the written
config.json rebuilds the same run (``--config``), ``--resume`` alone continues with the saved settings, and a bench
run folder's config.json serves ``--config``, ``render`` and ``eval``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
import torch
from v2g.reference_pipelines.cli import main
from v2g.reference_pipelines.cli.resolve import resolve_train
from v2g.reference_pipelines.cli.train import parse_train_argv
from v2g.reference_pipelines.config import PipelineConfig

from v2g import V2GConfig

from ..helpers import StopAtCoRefinement, record_teachers, tiny_config, train_argv

#: Options of the configured run: a field of every section and of V2G, a tuple, a None and the old flags.
OPTIONS = (
    "--seed",
    "3",
    "--init.knn",
    "4",
    "--optim.sh-degree",
    "1",
    "--densify.max-gaussians",
    "300",
    "--loop.background",
    "1",
    "1",
    "1",
    "--v2g.lambda-v2g",
    "0.028",
    "--v2g.strides",
    "1",
    "--v2g.reference-width",
    "none",
    "--v2g-target-depth",
    "render",
)


@pytest.fixture(scope="module")
def configured_run(tiny_scene_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("configured") / "run"
    assert main(train_argv(tiny_scene_dir, out, *OPTIONS)) == 0
    return out


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_the_options_reach_the_run(configured_run: Path) -> None:
    config = json.loads((configured_run / "config.json").read_text())
    p, v = config["pipeline"], config["v2g"]
    assert p["seed"] == 3 and p["init"]["knn"] == 4 and p["optim"]["sh_degree"] == 1
    assert p["densify"]["max_gaussians"] == 300 and p["loop"]["background"] == [1.0, 1.0, 1.0]
    assert p["loop"]["v2g_target_depth"] == "render"
    assert (
        v["lambda_v2g"] == 0.028 and v["strides"] == [1] and v["reference_width"] is None and v["seed"] == 3
    )
    run = config["run"]
    assert (
        run["seed"] == 3 and run["iterations"] == 12 and run["families"] is None and run["restorer"] == "none"
    )


def test_config_json_rebuilds_the_same_run(configured_run: Path, tmp_path: Path) -> None:
    saved = json.loads((configured_run / "config.json").read_text())
    plan = resolve_train(
        parse_train_argv(["train", "--config", str(configured_run / "config.json"), "--out", "x"])
    )
    assert plan.cfg.to_dict() == PipelineConfig.from_dict(saved["pipeline"]).to_dict()
    assert plan.v2g.to_dict() == V2GConfig.from_dict(saved["v2g"]).to_dict()
    assert (
        json.loads(json.dumps(plan.cfg.to_dict())) == saved["pipeline"] and plan.v2g.to_dict() == saved["v2g"]
    )
    o = plan.options
    assert (o.data, o.views, o.restorer, o.downscale) == (saved["run"]["data"], 3, "none", 1.0)
    # and a run from it writes the identical config.json
    again = tmp_path / "again"
    assert (
        main(["train", "--config", str(configured_run / "config.json"), "--out", str(again), "--quiet"]) == 0
    )
    assert json.loads((again / "config.json").read_text()) == saved


def test_resume_alone_uses_the_saved_settings(
    configured_run: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["train", "--out", str(configured_run), "--resume", "--quiet"]) == 0  # no --data, no options
    assert (
        main(["train", "--out", str(configured_run), "--resume", "--quiet", "--seed", "3", "--views", "3"])
        == 0
    )
    capsys.readouterr()
    before = _files(configured_run)
    assert main(["train", "--out", str(configured_run), "--resume", "--densify.max-gaussians", "400"]) == 2
    err = capsys.readouterr().err
    assert "was written with other settings" in err and err.count("\n") == 1
    assert "densify.max_gaussians: saved 300, now 400 (from --densify.max-gaussians)" in err
    assert main(["train", "--out", str(configured_run), "--resume", "--preset", "paper"]) == 2
    err = capsys.readouterr().err
    assert "loop.clip_frames: saved 13, now 49 (from --preset paper)" in err
    assert "downscale: saved 1.0, now 1.0" not in err  # only what differs
    assert main(["train", "--out", str(configured_run), "--resume", "--restorer", "classical"]) == 2
    assert "restorer: saved 'none', now 'classical' (from --restorer)" in capsys.readouterr().err
    assert _files(configured_run) == before  # the refused resumes changed nothing


def test_help_lists_every_option_and_the_precedence(capsys: pytest.CaptureFixture[str]) -> None:
    from v2g.reference_pipelines.cli import build_parser
    from v2g.reference_pipelines.cli.config_options import field_options

    with pytest.raises(SystemExit):
        build_parser().parse_args(["train", "--help"])
    text = capsys.readouterr().out
    assert all(o.flag in text for o in field_options())
    assert (
        "precedence, lowest first" in text and "--preset paper" in text and "--config" in text
    )  # the epilog


def _bad_configs(tmp_path: Path) -> dict[str, Path]:
    files = {
        "unknown": {"pipeline": {"densify": {"max_gaussian": 5}}},
        "section": {"pipelin": {}},
        "type": {"pipeline": {"loop": {"clip_frames": "13"}}},
    }
    out = {}
    for name, payload in files.items():
        out[name] = tmp_path / f"{name}.json"
        out[name].write_text(json.dumps(payload))
    return out


@pytest.mark.parametrize(
    ("extra", "match"),
    [
        (["--densify.max-gaussians", "many"], "--densify.max-gaussians: expected an integer, got 'many'"),
        (["--densify.max-gaussians", "0"], "--densify.max-gaussians: expected >= 1, got 0"),
        (["--loop.background", "1", "2", "0"], "--loop.background: expected three floats in [0, 1]"),
        (["--v2g.lambda-v2g", "-1"], "--v2g.lambda-v2g: V2GConfig: expected lambda_v2g >= 0"),
        (["--v2g.strides", "0"], "--v2g.strides: V2GConfig: expected strides to be positive ints"),
        (["--families", "textur"], "--families: degrade: unknown artefact families ['textur']"),
        (["--degrade", "0.5", "--families", "texture", "blurr"], "unknown artefact families ['blurr']"),
        (["--config", "{unknown}"], "unknown key(s) ['max_gaussian'] in 'densify'"),
        (["--config", "{section}"], "unknown key(s) ['pipelin']"),
        (["--config", "{type}"], "expected loop.clip_frames to be an integer"),
        (["--config", "{missing}"], "no such file"),
        (["--preset", "paper", "--iterations", "2"], "expected at least 3 iterations"),
        (["--no-v2g", "--loop.use-v2g", "true"], "--no-v2g and --loop.use-v2g"),
    ],
)
def test_nothing_is_written_before_validation(
    tiny_scene_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], match: str
) -> None:
    files: dict[str, Any] = {**_bad_configs(tmp_path), "missing": tmp_path / "missing.json"}
    extra = [str(files[e[1:-1]]) if e.startswith("{") else e for e in extra]  # "{name}": that config file
    run = tmp_path / "run"
    assert main(train_argv(tiny_scene_dir, run, *extra)) == 2
    err = capsys.readouterr().err
    assert match in err and err.count("\n") == 1, err
    assert not run.exists()  # no folder, so no config.json or any other file


def test_a_refused_resume_leaves_a_folder_without_checkpoint_as_it_was(
    tiny_scene_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A folder killed before its first checkpoint is cleared and restarted by --resume, but only once the options
    are valid."""
    run = tmp_path / "run"
    run.mkdir()
    config = {"pipeline": PipelineConfig().to_dict(), "run": {"data": str(tiny_scene_dir)}, "v2g": None}
    (run / "config.json").write_text(json.dumps(config))
    (run / "log.jsonl").write_text('{"step": 0}\n')
    before = _files(run)
    assert main(train_argv(tiny_scene_dir, run, "--resume", "--families", "textur")) == 2
    assert "unknown artefact families ['textur']" in capsys.readouterr().err
    assert _files(run) == before


@pytest.mark.skipif(
    torch.cuda.is_available(), reason="checks the warning given before the missing-CUDA error"
)
def test_cuda_warning_comes_before_anything_is_written(tiny_scene_dir: Path, tmp_path: Path) -> None:
    with pytest.warns(UserWarning, match=r"CPU-budget limits still in force.*--preset paper"):
        assert main(train_argv(tiny_scene_dir, tmp_path / "run", "--device", "cuda")) == 2
    assert not (tmp_path / "run").exists()


def test_bench_run_folders_are_read_by_config_render_and_eval(bench_scene: Path, tmp_path: Path) -> None:
    """A bench run (written by the runner's own code path) gives --config its settings (its flow teacher too), and
    render/eval its scene."""
    from v2g.reference_pipelines.bench.jobs import restorer_factory
    from v2g.reference_pipelines.bench.methods import expand_methods
    from v2g.reference_pipelines.bench.runner import run_method
    from v2g.reference_pipelines.evaluate.views import EvalScene
    from v2g.reference_pipelines.render import make_renderer
    from v2g.reference_pipelines.session import load_scene

    scene, split = load_scene(bench_scene, 3, 1.0)
    spec = expand_methods(["v2g:classical@dis_min_width=512"])[0]
    out = tmp_path / "bench_run"
    run_method(
        spec,
        scene,
        split.train,
        EvalScene.from_scene(scene, split.test),
        split.test,
        tiny_config(),
        1,
        out,
        make_restorer=restorer_factory(scene),
        degrade_level=0.0,
        renderer=make_renderer("cpu"),
        progress=None,
        downscale=1.0,
    )
    saved = json.loads((out / "config.json").read_text())
    plan = resolve_train(parse_train_argv(["train", "--config", str(out / "config.json"), "--out", "x"]))
    assert (
        json.loads(json.dumps(plan.cfg.to_dict())) == saved["pipeline"] and plan.v2g.to_dict() == saved["v2g"]
    )
    assert (plan.options.data, plan.options.restorer, plan.cfg.seed, plan.v2g.seed) == (
        str(bench_scene),
        "classical",
        1,
        1,
    )
    assert (plan.options.dis_preset, plan.options.dis_min_width) == ("medium", 512)  # the run's teacher
    assert main(["render", "--run", str(out), "--out", str(tmp_path / "r"), "--frames", "0"]) == 0
    assert len(list((tmp_path / "r" / "rgb").glob("*.png"))) == len(split.test)
    assert main(["eval", "--run", str(out), "--out", str(tmp_path / "e")]) == 0


def test_the_flow_teacher_options_reach_the_co_refinement_and_config_json(
    tiny_scene_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``--dis-preset`` / ``--dis-min-width`` build the teacher the co-refinement (its V2G term) is given, and
    ``config.json`` records them for ``--config`` and ``--resume``."""
    from v2g.reference_pipelines.cli.train import train_run

    given = record_teachers(monkeypatch)
    for extra, expected in (
        ((), ("medium", 256)),
        (("--dis-preset", "fast", "--dis-min-width", "512"), ("fast", 512)),
        (("--dis-min-width", "none"), ("medium", None)),
    ):
        out = tmp_path / f"run{len(given)}"
        with pytest.raises(StopAtCoRefinement):
            train_run(parse_train_argv(train_argv(tiny_scene_dir, out, *extra)))
        teacher = given[-1]
        assert (teacher.preset, teacher.min_finest_width) == expected
        run = json.loads((out / "config.json").read_text())["run"]
        assert (run["dis_preset"], run["dis_min_width"]) == expected
        plan = resolve_train(parse_train_argv(["train", "--config", str(out / "config.json"), "--out", "x"]))
        assert (plan.options.dis_preset, plan.options.dis_min_width) == expected


def test_resume_refuses_another_flow_teacher(
    configured_run: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    before = _files(configured_run)
    assert main(["train", "--out", str(configured_run), "--resume", "--dis-min-width", "512"]) == 2
    assert "dis_min_width: saved 256, now 512 (from --dis-min-width)" in capsys.readouterr().err
    assert main(["train", "--out", str(configured_run), "--resume", "--dis-preset", "fast"]) == 2
    assert "dis_preset: saved 'medium', now 'fast' (from --dis-preset)" in capsys.readouterr().err
    assert _files(configured_run) == before
