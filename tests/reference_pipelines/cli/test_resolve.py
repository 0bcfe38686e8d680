"""Where a run's settings come from: preset < --config < --iterations < options, the old flags, the seeds, the
``--device cuda`` warning, and the demo's and the bench's options. Resolution reads but never writes or trains, so
these tests run no training."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import pytest
from v2g.reference_pipelines.cli import build_parser
from v2g.reference_pipelines.cli.resolve import resolve_train
from v2g.reference_pipelines.cli.train import parse_train_argv
from v2g.reference_pipelines.config import PipelineConfig

from v2g import V2GConfig
from v2g.errors import ConfigError


def _plan(tmp_path: Path, *extra: str):
    return resolve_train(
        parse_train_argv(["train", "--data", "scene", "--out", str(tmp_path / "run"), *extra])
    )


def _write(path: Path, payload: object) -> Path:
    path.write_text(json.dumps(payload))
    return path


def test_defaults_are_the_cpu_preset(tmp_path: Path) -> None:
    plan = _plan(tmp_path)
    assert plan.cfg == PipelineConfig.cpu() and plan.v2g == V2GConfig(seed=0)
    o = plan.options
    assert (o.views, o.restorer, o.degrade, o.downscale, o.device, o.seed, o.no_v2g) == (
        3,
        "classical",
        0.0,
        2.0,
        "cpu",
        0,
        False,
    )
    assert plan.families == "motion" and plan.saved is None and not plan.resume
    assert not (tmp_path / "run").exists()


def test_precedence_preset_then_config_then_options(tmp_path: Path) -> None:
    file = _write(
        tmp_path / "c.json",
        {
            "pipeline": {"densify": {"max_gaussians": 777, "every": 33}},
            "run": {"views": 4, "restorer": "none"},
            "v2g": {"lambda_v2g": 0.02},
        },
    )
    plan = _plan(
        tmp_path, "--preset", "paper", "--config", str(file), "--densify.every", "44", "--views", "5"
    )
    d = plan.cfg.densify
    assert d.max_gaussians == 777  # the file over the preset
    assert d.every == 44  # the option over the file
    assert d.start == 500 and plan.cfg.loop.clip_frames == 49  # the preset where the file says nothing
    assert plan.options.views == 5 and plan.options.restorer == "none"
    assert plan.options.downscale == 1.0  # the paper preset's full resolution
    assert plan.v2g.lambda_v2g == 0.02 and plan.v2g.beta == 1.0
    s = plan.sources
    assert s["densify.max_gaussians"] == f"--config {file}" and s["densify.every"] == "--densify.every"
    assert s["loop.clip_frames"] == "--preset paper" and s["views"] == "--views"
    assert s["v2g.lambda_v2g"] == f"--config {file}"


def test_iterations_rescale_the_layers_and_options_override_the_rescaled_values(tmp_path: Path) -> None:
    plan = _plan(tmp_path, "--iterations", "150", "--densify.every", "7")
    assert plan.cfg.total_iterations == 150 and plan.cfg.densify.every == 7
    assert plan.cfg.densify.stop == 100  # rescaled from 1000
    assert plan.sources["densify.stop"] == "--iterations 150"
    paper = _plan(tmp_path, "--preset", "paper", "--iterations", "3000").cfg
    assert paper.total_iterations == 3000 and paper.loop.iterations_initial == 700
    assert paper.densify.stop == 1500 and paper.optim.sh_degree_every == 100
    # a schedule that already has N steps is kept as it is (a --config of a rescaled run, --iterations again)
    assert _plan(tmp_path, "--iterations", "1500").cfg == PipelineConfig()


def test_seed_seeds_both_unless_v2g_seed_is_given(tmp_path: Path) -> None:
    plan = _plan(tmp_path, "--seed", "5")
    assert plan.cfg.seed == 5 and plan.v2g.seed == 5
    plan = _plan(tmp_path, "--seed", "5", "--v2g.seed", "9")
    assert plan.cfg.seed == 5 and plan.v2g.seed == 9
    file = _write(tmp_path / "c.json", {"pipeline": {"seed": 3}, "v2g": {"seed": 3}})
    assert _plan(tmp_path, "--config", str(file)).v2g.seed == 3
    plan = _plan(tmp_path, "--config", str(file), "--seed", "4")
    assert plan.cfg.seed == 4 and plan.v2g.seed == 4
    only_pipeline = _write(tmp_path / "p.json", {"pipeline": {"seed": 6}})
    assert _plan(tmp_path, "--config", str(only_pipeline)).v2g.seed == 6  # V2G follows the pipeline's seed


def test_old_flags_set_their_fields_and_must_agree_with_the_new_options(tmp_path: Path) -> None:
    assert _plan(tmp_path, "--no-v2g").cfg.loop.use_v2g is False
    assert _plan(tmp_path, "--loop.use-v2g", "false").options.no_v2g is True
    assert _plan(tmp_path, "--v2g-target-depth", "render").cfg.loop.v2g_target_depth == "render"
    assert _plan(tmp_path, "--no-v2g", "--loop.use-v2g", "false").cfg.loop.use_v2g is False
    with pytest.raises(ConfigError, match="--no-v2g and --loop.use-v2g: they set loop.use_v2g"):
        _plan(tmp_path, "--no-v2g", "--loop.use-v2g", "true")


def test_values_out_of_range_name_their_source(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"^--densify.max-gaussians: expected >= 1, got 0\.$"):
        _plan(tmp_path, "--densify.max-gaussians", "0")
    file = _write(tmp_path / "c.json", {"pipeline": {"loop": {"clip_frames": 2}}, "run": {"degrade": 3}})
    with pytest.raises(ConfigError, match=r"--config .*c.json: --degrade: expected a level in \[0, 1\]"):
        _plan(tmp_path, "--config", str(file))
    with pytest.raises(
        ConfigError, match=r"--config .*: expected loop.clip_frames >= 3.*set it with --loop.clip"
    ):
        _plan(tmp_path, "--config", str(file), "--degrade", "0")
    bad_v2g = _write(tmp_path / "v.json", {"v2g": {"beta": 0}})
    with pytest.raises(
        ConfigError, match=r"--config .*v.json: V2GConfig: expected beta > 0.*set it with --v2g.beta"
    ):
        _plan(tmp_path, "--config", str(bad_v2g))
    with pytest.raises(ConfigError, match=r"--v2g.gamma: V2GConfig: expected gamma >= 0, got -1.0\.$"):
        _plan(tmp_path, "--v2g.gamma", "-1")
    with pytest.raises(ConfigError, match="--data: the scene folder"):
        resolve_train(parse_train_argv(["train", "--out", str(tmp_path / "x")]))


@pytest.mark.parametrize(
    ("payload", "match"),
    [
        ({"pipelin": {}}, r"unknown key\(s\) \['pipelin'\]; known: \['pipeline', 'run', 'v2g'\]"),
        ({"pipeline": {"dense": {}}}, r"unknown key\(s\) \['dense'\] in 'pipeline'"),
        ({"pipeline": {"densify": {"max_gaussian": 5}}}, r"unknown key\(s\) \['max_gaussian'\] in 'densify'"),
        ({"v2g": {"lambda": 0.1}}, r"unknown key\(s\) \['lambda'\] in 'v2g'"),
        ({"run": {"view": 3}}, r"unknown key\(s\) \['view'\] in 'run'"),
        (
            {"pipeline": {"densify": {"max_gaussians": "5"}}},
            "expected densify.max_gaussians to be an integer",
        ),
        ({"pipeline": {"loop": 3}}, "expected 'loop' to be an object"),
        ({"run": {"views": "3"}}, r"expected run.views to be int, got '3' \(its option: --views\)"),
        ([1, 2], "expected a JSON object"),
    ],
)
def test_config_file_keys_and_types_are_checked(tmp_path: Path, payload: object, match: str) -> None:
    file = _write(tmp_path / "c.json", payload)
    with pytest.raises(ConfigError, match=match):
        _plan(tmp_path, "--config", str(file))


def test_config_file_that_is_missing_or_not_json(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="--config .*nothere.json: no such file"):
        _plan(tmp_path, "--config", str(tmp_path / "nothere.json"))
    (tmp_path / "x.json").write_text("{not json")
    with pytest.raises(ConfigError, match="not a JSON file"):
        _plan(tmp_path, "--config", str(tmp_path / "x.json"))


def test_a_bench_run_config_without_v2g_gives_the_default_regularizer(tmp_path: Path) -> None:
    file = _write(
        tmp_path / "c.json",
        {
            "pipeline": {"seed": 2},
            "run": {"data": "scene", "views": 3, "restorer": "none", "families": [], "method": "3dgs"},
            "v2g": None,
        },
    )
    plan = _plan(tmp_path, "--config", str(file))
    assert plan.v2g == V2GConfig(seed=2) and plan.families == "motion"


def test_cuda_warns_while_cpu_budget_limits_are_in_force(tmp_path: Path) -> None:
    with pytest.warns(UserWarning, match=r"densify.max_gaussians 10000 \(--densify.max-gaussians\)") as rec:
        _plan(tmp_path, "--device", "cuda")
    message = str(rec[0].message)
    for text in ("loop.clip_frames 13 (--loop.clip-frames)", "downscale 2 (--downscale)", "--preset paper"):
        assert text in message
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _plan(tmp_path, "--device", "cuda", "--preset", "paper")
        _plan(tmp_path, "--device", "cpu")  # only cuda warns
        # limits set on purpose on the command line, even at the CPU values, are not "still in force"
        _plan(
            tmp_path,
            "--device",
            "cuda",
            "--densify.max-gaussians",
            "10000",
            "--init.max-points",
            "20000",
            "--loop.clip-frames",
            "13",
            "--iterations",
            "1500",
            "--downscale",
            "2",
        )
    with pytest.warns(UserWarning, match="densify.max_gaussians") as rec:
        _plan(tmp_path, "--device", "cuda", "--loop.clip-frames", "13")
    assert "clip_frames" not in str(rec[0].message)
    cpu_run = _write(tmp_path / "c.json", {"pipeline": PipelineConfig().to_dict()})
    with pytest.warns(UserWarning, match="densify.max_gaussians 10000"):  # values from a CPU run's file count
        _plan(tmp_path, "--device", "cuda", "--preset", "paper", "--config", str(cpu_run))


def test_bench_takes_the_preset_and_the_pipeline_options() -> None:
    from v2g.reference_pipelines.cli.bench import base_config_from_args

    args = build_parser().parse_args(
        ["bench", "--preset", "paper", "--iterations", "3000", "--densify.max-gaussians", "5000"]
    )
    cfg, downscale = base_config_from_args(args)
    assert cfg.total_iterations == 3000 and cfg.densify.max_gaussians == 5000 and downscale == 1.0
    cfg, downscale = base_config_from_args(build_parser().parse_args(["bench", "--downscale", "4"]))
    assert cfg == PipelineConfig() and downscale == 4.0
    for option in ("--v2g.lambda-v2g", "--loop.use-v2g", "--loop.log-every"):  # set per method by the bench
        with pytest.raises(SystemExit):
            build_parser().parse_args(["bench", option, "1"])


def test_demo_passes_the_options_to_both_runs(tmp_path: Path) -> None:
    from v2g.reference_pipelines.cli.demo import _demo_train_argv

    args = build_parser().parse_args(
        ["demo", "--preset", "paper", "--densify.max-gaussians", "5000", "--v2g.lambda-v2g", "0.028"]
    )
    for no_v2g in (False, True):
        argv = _demo_train_argv(args, tmp_path / "scene", tmp_path / "out", no_v2g)
        plan = resolve_train(parse_train_argv(argv))
        assert plan.cfg.densify.max_gaussians == 5000 and plan.cfg.loop.clip_frames == 49
        assert plan.v2g.lambda_v2g == 0.028 and plan.options.downscale == 1.0
        assert plan.cfg.loop.use_v2g is not no_v2g and plan.cfg.total_iterations == 600
    with pytest.raises(SystemExit):
        build_parser().parse_args(
            ["demo", "--loop.use-v2g", "false"]
        )  # the one setting the two runs differ in


def test_the_flow_teacher_options_resolve_and_check(tmp_path: Path) -> None:
    """``--dis-preset`` / ``--dis-min-width`` (run options): defaults, ``none``, a config file, and bad values."""
    o = _plan(tmp_path).options
    assert (o.dis_preset, o.dis_min_width) == ("medium", 256)  # v2g.DISTeacher()'s own defaults
    o = _plan(tmp_path, "--dis-preset", "FAST", "--dis-min-width", "none").options
    assert (o.dis_preset, o.dis_min_width) == ("fast", None)
    assert _plan(tmp_path, "--dis-min-width", "512").options.dis_min_width == 512
    file = _write(tmp_path / "c.json", {"run": {"dis_preset": "ultrafast", "dis_min_width": None}})
    o = _plan(tmp_path, "--config", str(file)).options
    assert (o.dis_preset, o.dis_min_width) == ("ultrafast", None)
    assert _plan(tmp_path, "--config", str(file), "--dis-min-width", "300").options.dis_min_width == 300
    with pytest.raises(ConfigError, match=r"^--dis-preset: DISTeacher: unknown preset 'slow'"):
        _plan(tmp_path, "--dis-preset", "slow")
    bad = _write(tmp_path / "b.json", {"run": {"dis_preset": "slow"}})
    with pytest.raises(ConfigError, match=r"--config .*b.json: --dis-preset: DISTeacher: unknown preset"):
        _plan(tmp_path, "--config", str(bad))
    bad = _write(tmp_path / "w.json", {"run": {"dis_min_width": 0}})
    with pytest.raises(
        ConfigError, match=r"--config .*w.json: --dis-min-width: DISTeacher: min_finest_width"
    ):
        _plan(tmp_path, "--config", str(bad))
    bad = _write(tmp_path / "t.json", {"run": {"dis_min_width": "512"}})
    with pytest.raises(
        ConfigError, match=r"expected run.dis_min_width to be int or NoneType.*--dis-min-width"
    ):
        _plan(tmp_path, "--config", str(bad))
    # argparse refuses these: "argument --dis-min-width: expected a width in pixels ..."
    for text in ("0", "-3", "wide", "2.5", "\u00b2", ""):
        with pytest.raises(SystemExit):
            parse_train_argv(["train", "--data", "s", "--out", "o", "--dis-min-width", text])
