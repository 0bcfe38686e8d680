"""``bi-flowgs bench``: method specs, identical settings across methods, the report folder, statistics."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from v2g.reference_pipelines.bench.methods import DegradingRestorer, MethodSpec, expand_methods, parse_method
from v2g.reference_pipelines.bench.plots import line_chart, tile_grid
from v2g.reference_pipelines.bench.runner import method_config, v2g_config, v2g_statistics
from v2g.reference_pipelines.bench.suite import _mean_spread
from v2g.reference_pipelines.cli.bench import add_bench_parser, settings_from_args
from v2g.reference_pipelines.config import PipelineConfig
from v2g.reference_pipelines.restorers.degrade import degrade

from v2g.errors import ConfigError

from ..helpers import StopAtCoRefinement, record_teachers, tiny_config


# -- the tiny bench (2 seeds, pseudo-views without V2G, with V2G, and with V2G at another lambda / raw pixels)
def test_report_folder(tiny_bench: dict[str, Any]) -> None:
    out: Path = tiny_bench["out"]
    for name in ("report.md", "index.html", "results.json", "curves_3views.png", "renders_3views.png"):
        assert (out / name).is_file(), name
    maps = sorted((out / "reprojection" / "3views").iterdir())
    assert len(maps) == 3 * 3  # three methods x three test-view pairs
    text = (out / "report.md").read_text()
    for m in ("pseudo:classical", "v2g:classical", "v2g:classical@lam=0.028@raw"):
        assert f"| {m} |" in text
    assert "Geo. Avg against **pseudo:classical**" in text and "Identical settings across methods" in text
    assert " ± " in text and "LPIPS n/a" in text
    html = (out / "index.html").read_text()
    assert "<table>" in html and '<img src="curves_3views.png"' in html
    res = json.loads((out / "results.json").read_text())
    assert res["lpips_unavailable"] and all(row["lpips"] is None for row in res["table"]["3"].values())
    assert res["table"]["3"]["pseudo:classical"]["geo_avg"] == [0.0, 0.0]
    ps = [res["per_seed"][f"3/{s}"]["metrics"]["v2g:classical"]["psnr"] for s in (0, 1)]
    assert res["table"]["3"]["v2g:classical"]["psnr"] == pytest.approx([np.mean(ps), np.std(ps, ddof=1)])


def test_identical_settings_across_methods(tiny_bench: dict[str, Any]) -> None:
    runs = tiny_bench["result"]["_runs"]
    for seed in (0, 1):
        fps = [
            runs[(3, seed, m)].fingerprint
            for m in ("pseudo:classical", "v2g:classical", "v2g:classical@lam=0.028@raw")
        ]
        for key in ("test_views", "trajectories", "real_draws", "pseudo_draws"):
            assert len({f[key] for f in fps}) == 1, key
        assert fps[1]["v2g_pairs"] == fps[2]["v2g_pairs"] != "none"
        assert fps[0]["v2g_pairs"] == "none"
        assert all(tiny_bench["result"]["identical"][3][seed].values())
    # the fingerprints do see a difference: the seeds draw different views
    assert (
        runs[(3, 0, "v2g:classical")].fingerprint["real_draws"]
        != runs[(3, 1, "v2g:classical")].fingerprint["real_draws"]
    )
    # the same test views were evaluated with the same points for every method (appendix C intersection)
    per = tiny_bench["result"]["per_seed"]["3/0"]["metrics"]
    assert len({row["num_points"] for row in per.values()}) == 1


def test_curves_and_v2g_statistics(tiny_bench: dict[str, Any]) -> None:
    result = tiny_bench["result"]
    total = tiny_config().total_iterations
    for (_, _, name), r in result["_runs"].items():
        steps = [c["step"] for c in r.curve]
        assert steps == [0, 8, 16, total]
        assert all(math.isfinite(c["psnr"]) and c["abs_rel"] >= 0 for c in r.curve)
        assert r.ms_per_step > 0 and r.steps == total
        assert bool(r.v2g) == name.startswith("v2g")
    stats = result["v2g_stats"][3]["v2g:classical"]
    assert 0 < stats["active"][0] <= 2 * tiny_config().loop.iterations_per_round
    # the trust gates' figures are aggregated over seeds like the others (mean, spread) and reach the report
    per_run = [r.v2g for (_, _, name), r in result["_runs"].items() if name == "v2g:classical"]
    for key in (
        "mean_reliability",
        "mean_edge_coverage",
        "mean_arbitration_coverage",
        "mean_infinity_coverage",
        "mean_residual_teacher",
    ):
        values = [r[key] for r in per_run]
        assert stats[key][0] == pytest.approx(float(np.mean(values)))
    assert 0 <= stats["mean_reliability"][0] <= 1
    report = (tiny_bench["out"] / "report.md").read_text()
    assert "cover: teacher / geometry / edge band / arbitration / at infinity" in report
    # every run folder's tensorboard file holds the curve as test/* scalars
    acc_mod = pytest.importorskip("tensorboard.backend.event_processing.event_accumulator")
    folders = sorted({p.parent for p in tiny_bench["out"].rglob("events.out.tfevents.*")})
    assert len(folders) == len(result["_runs"])

    # each run() call of the bench writes its own event file, read back in file-name order: compare by step
    def points(acc: Any, tag: str) -> list[tuple[int, float]]:
        return sorted((e.step, e.value) for e in acc.Scalars(tag))

    for folder in folders:
        acc = acc_mod.EventAccumulator(str(folder))
        acc.Reload()
        assert [st for st, _ in points(acc, "test/psnr")] == [0, 8, 16, total]
        assert [st for st, _ in points(acc, "test/abs_rel")] == [0, 8, 16, total]
    curve = result["_runs"][next(k for k in result["_runs"] if k[2] == "v2g:classical")].curve
    acc = acc_mod.EventAccumulator(str(next(f for f in folders if f.name == "v2g_classical")))
    acc.Reload()
    assert [v for _, v in points(acc, "test/psnr")] == pytest.approx([c["psnr"] for c in curve])
    vs = result["vs_no_v2g"][3]["v2g:classical"]
    assert vs["baseline"] == "pseudo:classical" and len(vs["geo_avg"]) == 2


def test_runs_are_cached(tiny_bench: dict[str, Any]) -> None:
    from v2g.reference_pipelines.bench.suite import run_bench

    settings = tiny_bench["settings"]
    lines: list[str] = []
    settings.progress = lines.append
    again = run_bench(settings)
    assert len(lines) == 6 and all("cached" in ln for ln in lines)
    assert again["table"] == tiny_bench["result"]["table"]


def test_run_key_names_the_teacher_of_v2g_runs(bench_scene: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from v2g.reference_pipelines.bench.runner import run_key
    from v2g.reference_pipelines.session import load_scene

    import v2g

    scene, split = load_scene(bench_scene, 3, 1.0)

    def key(method: str) -> dict[str, Any]:
        args = (scene, split.train, split.test, tiny_config(), 0, 0.5, 8, None)
        return run_key(parse_method(method), *args)

    assert key("v2g:classical")["teacher"] == v2g.DISTeacher().describe()
    assert "teacher" not in key("pseudo:classical")  # trains without the teacher: its cache stays valid
    before = key("v2g:classical")
    # a teacher option is another run, and the key names that teacher
    assert key("v2g:classical@dis_min_width=512")["teacher"]["min_finest_width"] == 512
    same = key("v2g:classical@dis_min_width=256")  # the default's value: the same teacher and settings
    assert same.pop("method") == "v2g:classical@dis_min_width=256"
    assert same == {k: v for k, v in before.items() if k != "method"}
    monkeypatch.setattr(v2g.DISTeacher, "describe", lambda self: {"teacher": "dis", "rule": -1})
    assert key("v2g:classical") != before


def test_run_key_names_the_sky_only_when_it_is_on(bench_scene: Path) -> None:
    """Off, the sky's settings determine nothing: a run cached before they existed keeps its key."""
    from v2g.reference_pipelines.bench.runner import SKY_FIELDS, method_config, run_key
    from v2g.reference_pipelines.session import load_scene

    scene, split = load_scene(bench_scene, 3, 1.0)

    def key(cfg: Any) -> dict[str, Any]:
        return run_key(parse_method("pseudo:classical"), scene, split.train, split.test, cfg, 0, 0.5, 8, None)

    off = key(tiny_config())
    assert not set(SKY_FIELDS) & set(off["config"]["loop"])
    full = json.loads(json.dumps(method_config(tiny_config(), parse_method("pseudo:classical"), 0).to_dict()))
    assert off["config"]["loop"] == {k: v for k, v in full["loop"].items() if k not in SKY_FIELDS}
    assert key(tiny_config(sky_lr=0.5)) == off  # no sky: its learning rate changes nothing
    on = key(tiny_config(sky=True))
    assert on["config"]["loop"]["sky"] is True and on["config"]["loop"]["sky_size"] == [8, 64]
    assert key(tiny_config(sky=True, sky_size=(4, 32))) != on


def test_teacher_options_reach_the_run(
    bench_scene: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``@dis_...`` builds the teacher the co-refinement (and so the V2G term) is given; V2GConfig is untouched."""
    from v2g.reference_pipelines.bench import runner
    from v2g.reference_pipelines.restorers.registry import make_restorer
    from v2g.reference_pipelines.session import load_scene

    spec = parse_method("v2g:oracle@dis_preset=fast@dis_min_width=none@dis_min_width=512")
    assert spec.teacher_overrides == (("dis_preset", "fast"), ("dis_min_width", "512"))  # the last value wins
    assert spec.name == "v2g:oracle@dis_preset=fast@dis_min_width=512" and parse_method(spec.name) == spec
    assert v2g_config(spec, 3) == v2g_config(parse_method("v2g:oracle"), 3)
    assert spec.counterpart() == MethodSpec("pseudo", "oracle")
    given = record_teachers(monkeypatch)
    scene, split = load_scene(bench_scene, 3, 1.0)
    with pytest.raises(StopAtCoRefinement):
        runner.run_method(
            spec,
            scene,
            split.train,
            None,  # type: ignore[arg-type]  # never evaluated: the run stops where it is built
            split.test,
            tiny_config(),
            0,
            tmp_path / "run",
            make_restorer=lambda name: make_restorer("none"),
            degrade_level=0.5,
            renderer=None,
        )
    (teacher,) = given
    assert (teacher.preset, teacher.min_finest_width) == ("fast", 512)


# -- specs ---------------------------------------------------------------------------------------------------
def test_parse_method_known_answers() -> None:
    assert parse_method("3dgs") == MethodSpec("3dgs")
    m = parse_method("v2g:oracle+texture,flicker@lam=0.028@raw")
    assert (m.kind, m.restorer, m.families, m.lambda_v2g, m.raw_pixels) == (
        "v2g",
        "oracle",
        ("texture", "flicker"),
        0.028,
        True,
    )
    assert m.name == "v2g:oracle+texture,flicker@lam=0.028@raw" and m.label.endswith("(oracle)")
    assert m.counterpart() == MethodSpec("pseudo", "oracle", ("texture", "flicker"))
    assert parse_method("pseudo:classical").counterpart() is None


@pytest.mark.parametrize(
    ("spec", "match"),
    [
        ("v2g", "cannot parse 'v2g'"),
        ("gs:oracle", "cannot parse"),
        ("pseudo:oracle@lam=0.1", "only apply to v2g"),
        ("v2g:oracle@lam=abc", "expected @lam=<number>"),
        ("v2g:oracle@fast", "unknown option @fast"),
        ("v2g:oracle+nonsense", "unknown artefact families"),
        ("pseudo:oracle@dis_min_width=512", "only apply to v2g"),
        ("v2g:oracle@dis_preset=slow", "@dis_preset: DISTeacher: unknown preset 'slow'"),
        ("v2g:oracle@dis_min_width=-3", "@dis_min_width: expected a width in pixels .* got '-3'"),
        ("v2g:oracle@dis_min_width=wide", "@dis_min_width: expected a width in pixels .* got 'wide'"),
        ("v2g:oracle@dis_min_width=0", "@dis_min_width: expected a width in pixels .* got '0'"),
        ("v2g:oracle@dis_preset=slow@dis_min_width=512", "@dis_preset: DISTeacher: unknown preset 'slow'"),
    ],
)
def test_parse_method_errors(spec: str, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        parse_method(spec)


def test_expand_methods_families_and_lambdas() -> None:
    names = [
        m.name
        for m in expand_methods(
            ["3dgs", "pseudo:oracle+texture"], families=["texture", "swim"], lambdas=[0.007, 0.028]
        )
    ]
    assert names == [
        "3dgs",
        "pseudo:oracle+texture",
        "v2g:oracle+texture",
        "pseudo:oracle+swim",
        "v2g:oracle+swim",
        "pseudo:oracle",
        "v2g:oracle@lam=0.007",
        "v2g:oracle@lam=0.007@raw",
        "v2g:oracle@lam=0.028",
        "v2g:oracle@lam=0.028@raw",
    ]


def test_method_configs_differ_only_where_they_should() -> None:
    base = tiny_config()
    a = method_config(base, parse_method("pseudo:oracle"), 3).to_dict()
    b = method_config(base, parse_method("v2g:oracle"), 3).to_dict()
    c = method_config(base, parse_method("3dgs"), 3)
    assert (
        a["loop"].pop("use_v2g") is False and b["loop"].pop("use_v2g") is True and a == b and a["seed"] == 3
    )
    assert c.loop.rounds == 0 and c.total_iterations == base.total_iterations
    assert v2g_config(parse_method("v2g:oracle@lam=0.007@raw"), 3).reference_width is None
    assert v2g_config(parse_method("v2g:oracle"), 3).reference_width == 720.0
    assert v2g_config(parse_method("v2g:oracle@lam=0.007"), 3).lambda_v2g == 0.007


def test_method_presets_start_from_the_named_v2g_config() -> None:
    import v2g

    assert v2g_config(parse_method("v2g:oracle@paper"), 3) == v2g.V2GConfig.paper(seed=3)
    assert v2g_config(parse_method("v2g:oracle@trust"), 3) == v2g.V2GConfig.trust(seed=3)
    assert v2g_config(parse_method("v2g:oracle@ungated"), 3) == v2g.V2GConfig.ungated(seed=3)
    # options after the preset override it
    got = v2g_config(parse_method("v2g:oracle@trust@bidirectional=false@edge_rtol=none"), 3)
    assert got == v2g.V2GConfig.trust(seed=3, bidirectional=False, edge_rtol=None)
    with pytest.raises(ConfigError, match="@trust"):
        parse_method("v2g:oracle@trusted")


def test_degrading_restorer_matches_degrade() -> None:
    from v2g.reference_pipelines.restorers.protocol import ClipToRestore

    import v2g

    g = torch.Generator().manual_seed(0)
    t, h, w = 4, 12, 16
    frames = torch.rand(t, 3, h, w, generator=g)
    K = torch.tensor([[12.0, 0, 8], [0, 12.0, 6], [0, 0, 1]]).expand(t, 3, 3)
    w2c = torch.eye(4).repeat(t, 1, 1)
    w2c[:, 0, 3] = torch.linspace(0, 0.2, t)
    clip = ClipToRestore(
        frames=frames,
        depths=torch.full((t, 1, h, w), 2.0),
        alphas=torch.ones(t, 1, h, w),
        cameras=v2g.Cameras(K, w2c, h, w),
        references={},
        clip_id="r0c0",
    )

    class Same:
        name = "same"

        def restore(self, c: Any) -> torch.Tensor:
            return c.frames

    assert torch.equal(DegradingRestorer(Same(), (), 0.5, 0).restore(clip), frames)
    got = DegradingRestorer(Same(), ("flicker",), 0.5, 7).restore(clip)
    want = degrade(
        frames, 0.5, ("flicker",), seed=7, clip_id="r0c0", depths=clip.depths, cameras=clip.cameras
    )
    assert torch.equal(got, want) and not torch.equal(got, frames)


def test_v2g_statistics_known_answer() -> None:
    log = [
        {"step": 0},
        {"step": 1, "v2g": {"skipped": "no clips"}},
        {
            "step": 2,
            "v2g": {
                "skipped": None,
                "share": 0.2,
                "cap_scale": 1.0,
                "valid_fraction": 0.5,
                "raw_loss": 1.0,
                "weight": 0.01,
            },
        },
        {
            "step": 3,
            "v2g": {
                "skipped": None,
                "share": 0.4,
                "cap_scale": 0.5,
                "valid_fraction": 0.3,
                "raw_loss": 3.0,
                "weight": 0.02,
            },
        },
    ]
    s = v2g_statistics(log)
    assert s["steps"] == 3 and s["active"] == 2 and s["skipped"] == {"no clips": 1}
    assert s["mean_share"] == pytest.approx(0.3) and s["cap_bind_rate"] == 0.5
    assert s["mean_valid_fraction"] == pytest.approx(0.4) and s["final_weight"] == 0.02
    assert v2g_statistics([{"step": 0}]) == {}


def test_mean_spread() -> None:
    assert _mean_spread([1.0, 3.0]) == pytest.approx((2.0, math.sqrt(2.0)))
    assert _mean_spread([2.5]) == 2.5 and _mean_spread([None]) is None
    assert math.isnan(_mean_spread([1.0, float("nan")]))  # type: ignore[arg-type]


# -- CLI -----------------------------------------------------------------------------------------------------
def _parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_bench_parser(parser.add_subparsers(dest="command"))
    return parser.parse_args(["bench", *argv])


def test_bench_parser_builds_settings(bench_scene: Path, tmp_path: Path) -> None:
    args = _parse(
        "--data",
        str(bench_scene),
        "--out",
        str(tmp_path),
        "--views",
        "3",
        "6",
        "--seeds",
        "2",
        "--methods",
        "3dgs",
        "--families",
        "texture",
        "--lambdas",
        "0.014",
        "--iterations",
        "30",
    )
    s = settings_from_args(args)
    assert s.views == [3, 6] and s.seeds == [0, 1] and s.base_config.total_iterations == 30
    assert [m.name for m in s.methods] == [
        "3dgs",
        "pseudo:oracle+texture",
        "v2g:oracle+texture",
        "pseudo:oracle",
        "v2g:oracle@lam=0.014",
        "v2g:oracle@lam=0.014@raw",
    ]
    assert s.resolved_baseline() == "3dgs"
    assert PipelineConfig().total_iterations != 30
    assert (s.tau, s.gt_points, s.fscore, s.fscore_icp) == (None, None, True, "auto")
    f = settings_from_args(
        _parse(
            "--data",
            str(bench_scene),
            "--tau",
            "0.2",
            "--gt-points",
            "p.npy",
            "--fscore-icp",
            "rigid",
            "--no-fscore",
        )
    )
    assert (f.tau, f.gt_points, f.fscore, f.fscore_icp) == (0.2, Path("p.npy"), False, "rigid")


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["--seeds", "0"], "--seeds: expected at least 1"),
        (["--degrade", "2"], "--degrade: expected a level in"),
        (["--methods"], "expected at least one method"),
        (["--methods", "v2g:"], "cannot parse"),
    ],
)
def test_bench_parser_errors(bench_scene: Path, argv: list[str], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        settings_from_args(_parse("--data", str(bench_scene), *argv))


def test_baseline_must_be_a_method(tiny_bench: dict[str, Any]) -> None:
    import dataclasses

    s = dataclasses.replace(tiny_bench["settings"], baseline="3dgs")
    with pytest.raises(ConfigError, match="--baseline: '3dgs' is not one of the methods"):
        s.resolved_baseline()


# -- figures -------------------------------------------------------------------------------------------------
def test_line_chart_and_grid() -> None:
    img = line_chart(
        {"a": [(0, 1.0), (10, 2.0)], "b": [(0, 2.0), (10, float("nan"))]},
        title="t",
        xlabel="x",
        ylabel="y",
        size=(120, 200),
    )
    assert img.shape == (120, 200, 3) and img.dtype == np.uint8 and (img != 255).any()
    grid = tile_grid([[np.zeros((10, 20, 3), np.uint8)] * 2, [np.zeros((5, 5, 3), np.uint8)]], gap=2)
    assert grid.shape == (10 + 2 + 10, 20 + 2 + 20, 3)


def test_report_only_reuses_runs_and_refuses_missing_ones(tiny_bench: dict[str, Any], tmp_path: Path) -> None:
    import dataclasses

    from v2g.reference_pipelines.bench.suite import run_bench

    lines: list[str] = []
    base = dataclasses.replace(tiny_bench["settings"], progress=lines.append, report_only=True)
    changed = dataclasses.replace(base, base_config=tiny_config(lambda_ssim=0.3))  # another key: still reused
    again = run_bench(changed)
    assert again["table"] == tiny_bench["result"]["table"]
    assert all("reused from" in ln and "'config'" in ln for ln in lines) and len(lines) == 6
    with pytest.raises(ConfigError, match="--report-only: no finished run at"):
        run_bench(dataclasses.replace(base, out=tmp_path))


def test_unavailable_restorer_fails_before_training(bench_scene: Path, tmp_path: Path) -> None:
    from v2g.reference_pipelines.bench.suite import BenchSettings, run_bench

    s = BenchSettings(
        data=bench_scene,
        out=tmp_path,
        methods=expand_methods(["3dgs", "v2g:oracle"]),
        base_config=tiny_config(),
        downscale=1.0,
        progress=None,
    )
    with pytest.raises(ConfigError, match="--restorer oracle needs --oracle"):
        run_bench(s)
    assert not (tmp_path / "runs").exists()


def test_bench_runs_are_run_folders(tiny_bench: dict[str, Any], bench_scene: Path, tmp_path: Path) -> None:
    """A bench run folder has the train format: render and eval rebuild it, and its metrics.json holds the same
    scores eval measures."""
    from v2g.reference_pipelines.cli import main
    from v2g.reference_pipelines.evaluate import evaluate_run
    from v2g.reference_pipelines.runs import RunFolder

    run = tiny_bench["out"] / "runs" / "3views" / "seed0" / "v2g_classical"
    assert {"config.json", "checkpoint.pt", "log.jsonl", "metrics.json", "result.pt"} <= {
        p.name for p in run.iterdir()
    }
    config = RunFolder(run).read_config()
    assert config["run"]["method"] == "v2g:classical" and config["run"]["no_v2g"] is False
    assert (
        main(
            [
                "render",
                "--run",
                str(run),
                "--data",
                str(bench_scene),
                "--out",
                str(tmp_path / "r"),
                "--frames",
                "0",
            ]
        )
        == 0
    )
    assert len(list((tmp_path / "r" / "rgb").glob("*.png"))) == 3
    m = evaluate_run(run, bench_scene, out=tmp_path / "eval")
    own = RunFolder(run).read_metrics()
    assert own is not None and m["ssim"] == pytest.approx(own["ssim"], rel=1e-6)
    assert m["psnr"] == pytest.approx(own["psnr"], rel=1e-6)
    # and the joint evaluation of the bench saw the same final model
    joint = tiny_bench["result"]["per_seed"]["3/0"]["metrics"]["v2g:classical"]
    assert joint["psnr"] == pytest.approx(own["psnr"], rel=1e-6)
