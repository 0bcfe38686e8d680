"""Multi-scene benches as cached jobs and their executors: local processes, submitit (local cluster), Ray (local).

The done-when of the multi-scene bench: a 3-scene x 2-method x 2-seed tiny bench gives the same report through
every executor (timings aside), each running the jobs for real in other processes.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from v2g.reference_pipelines.bench.executors import (
    BenchJobsFailed,
    LocalExecutor,
    RayExecutor,
    SubmititExecutor,
    run_jobs,
)
from v2g.reference_pipelines.bench.methods import expand_methods
from v2g.reference_pipelines.bench.report import write_report
from v2g.reference_pipelines.bench.runner import scene_fingerprint
from v2g.reference_pipelines.bench.scene_list import (
    BenchScene,
    parse_scene_line,
    read_scenes_file,
    scenes_from_data,
)
from v2g.reference_pipelines.bench.suite import BenchSettings, run_bench
from v2g.reference_pipelines.data.colmap import read_colmap

import v2g.eval as ve
from v2g.errors import ConfigError

from ..helpers import build_three_tiny_scenes, timing_free_reports, tiny_config


def _has(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


@pytest.fixture(scope="module")
def three_scenes(tmp_path_factory: pytest.TempPathFactory) -> list[BenchScene]:
    return [BenchScene(d.name, d) for d in build_three_tiny_scenes(tmp_path_factory.mktemp("scenes"))]


def _settings(scenes: list[BenchScene], out: Path) -> BenchSettings:
    cfg = tiny_config(rounds=1, iterations_initial=6, iterations_per_round=4, clip_frames=4)
    return BenchSettings(
        data=scenes[0].data,
        out=out,
        methods=expand_methods(["pseudo:classical", "v2g:classical"]),
        views=[3],
        seeds=[0, 1],
        base_config=cfg,
        downscale=1.0,
        eval_every=1000,
        fscore=False,
        progress=None,
        scenes=scenes,
        threads=1,
    )


def _bench(scenes: list[BenchScene], out: Path, executor: Any, **kw: Any) -> dict[str, Any]:
    s = _settings(scenes, out)
    result = run_bench(s, executor, **kw)
    write_report(result, s)
    return result


@pytest.fixture(scope="module")
def local_bench(three_scenes: list[BenchScene], tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("local")
    return {"out": out, "result": _bench(three_scenes, out, LocalExecutor(jobs=1))}


# -- the aggregated report --------------------------------------------------------------------------------------
def test_multi_scene_report_layout_and_aggregates(
    local_bench: dict[str, Any], three_scenes: list[BenchScene]
) -> None:
    out, result = local_bench["out"], local_bench["result"]
    for name in ("report.md", "index.html", "results.json"):
        assert (out / name).is_file()
    for s in "abc":
        assert (out / "scenes" / s / "report.md").is_file()
        assert (
            len(list((out / "scenes" / s / "runs" / "3views").rglob("result.pt"))) == 4
        )  # 2 seeds x 2 methods
    text = (out / "report.md").read_text()
    assert "| a · pseudo:classical |" in text and "| c · v2g:classical |" in text and "### All scenes" in text
    assert "| all scenes | v2g:classical | pseudo:classical |" in text
    agg = result["by_views"][3]
    assert agg["scenes"] == ["a", "b", "c"] and agg["seeds"] == [0, 1]
    per = result["_per_scene"]
    # the scenes differ (other splits) ...
    assert len({per[s]["per_seed"]["3/0"]["metrics"]["v2g:classical"]["psnr"] for s in "abc"}) == 3
    # ... rendering over all scenes is the arithmetic scene mean, per seed, then mean ± std over seeds
    for n in ("pseudo:classical", "v2g:classical"):
        means = [
            np.mean([per[s]["per_seed"][f"3/{sd}"]["metrics"][n]["psnr"] for s in "abc"]) for sd in (0, 1)
        ]
        assert agg["overall"][n]["psnr"] == pytest.approx([np.mean(means), np.std(means, ddof=1)])
        # geometry is pooled over the scenes' intersected points, not averaged: the points add up
        pts = [sum(per[s]["per_seed"][f"3/{sd}"]["metrics"][n]["num_points"] for s in "abc") for sd in (0, 1)]
        assert agg["overall"][n]["num_points"] == pytest.approx([np.mean(pts), np.std(pts, ddof=1)])
    # the pooled geometry, recomputed here from the three scenes' depth samples, per seed
    absrel, geo = {"pseudo:classical": [], "v2g:classical": []}, []
    for sd in (0, 1):
        samples: dict[str, list[Any]] = {n: [] for n in absrel}
        for s in "abc":
            ev = per[s]["_eval_scenes"][3]
            for n, lst in samples.items():
                r = per[s]["_runs"][(3, sd, n)].renders
                lst.append(
                    ve.sample_sparse_depth(ev.points, ev.K, ev.w2c, r.depth, r.alpha, visible=ev.visible)
                )
        pooled = ve.pooled_depth_metrics(samples)
        for n, vals in absrel.items():
            vals.append(pooled[n]["abs_rel"])
        geo.append(ve.geo_avg(pooled["v2g:classical"], pooled["pseudo:classical"]).value)
    for n, vals in absrel.items():
        assert agg["overall"][n]["abs_rel"] == pytest.approx([np.mean(vals), np.std(vals, ddof=1)])
    vs = agg["vs_no_v2g"]["all scenes"]["v2g:classical"]
    assert vs["baseline"] == "pseudo:classical"
    assert vs["geo_avg"] == pytest.approx([np.mean(geo), np.std(geo, ddof=1)])
    # per-scene V2G rows are each scene's own evaluation
    assert agg["vs_no_v2g"]["b"] == per["b"]["vs_no_v2g"][3]
    # the per-scene report is the single-scene report of that scene
    assert "Identical settings across methods" in (out / "scenes" / "b" / "report.md").read_text()


def test_rerun_is_cached_and_report_only_reports_what_finished(
    local_bench: dict[str, Any], three_scenes: list[BenchScene], tmp_path: Path
) -> None:
    lines: list[str] = []
    s = dataclasses.replace(_settings(three_scenes, local_bench["out"]), progress=lines.append)

    class NoJobs:
        name = "none"

        def run_batch(self, fn: Any, jobs: Any) -> Any:
            raise AssertionError(f"nothing to run, got {len(jobs)} jobs")

    again = run_bench(s, NoJobs())
    assert len(lines) == 12 and all("cached" in ln for ln in lines)
    assert again["by_views"] == local_bench["result"]["by_views"]
    # a partial bench: one run missing -> that (scene, views, seed) group is left out and named
    part = tmp_path / "part"
    shutil.copytree(local_bench["out"], part)
    (part / "scenes" / "b" / "runs" / "3views" / "seed1" / "v2g_classical" / "result.pt").unlink()
    partial = run_bench(dataclasses.replace(s, out=part, report_only=True, progress=None))
    assert partial["pending"] == ["b/3views/seed1"]
    assert partial["by_views"][3]["seeds"] == [0]  # every scene has seed 0 only in common
    assert partial["by_views"][3]["per_scene"]["a"] == local_bench["result"]["by_views"][3]["per_scene"]["a"]
    write_report(partial, s, part)
    assert "Not finished (left out): b/3views/seed1" in (part / "report.md").read_text()


def test_cache_key_names_the_scene_not_its_path(three_scenes: list[BenchScene], tmp_path: Path) -> None:
    a = read_colmap(three_scenes[0].data, downscale=1.0)
    moved = shutil.copytree(three_scenes[0].data, tmp_path / "elsewhere")
    assert scene_fingerprint(read_colmap(moved, downscale=1.0)) == scene_fingerprint(a)
    other = read_colmap(three_scenes[0].data, downscale=2.0)
    assert scene_fingerprint(other) != scene_fingerprint(a)
    a.points = a.points + 0.01
    assert scene_fingerprint(a) != scene_fingerprint(read_colmap(moved, downscale=1.0))


# -- executors: the same report from other processes ------------------------------------------------------------
@pytest.mark.slow
def test_local_process_pool_gives_the_same_report(
    local_bench: dict[str, Any], three_scenes: list[BenchScene], tmp_path: Path
) -> None:
    _bench(three_scenes, tmp_path, LocalExecutor(jobs=2, threads=1), per_task=3)
    assert timing_free_reports(tmp_path) == timing_free_reports(local_bench["out"])


@pytest.mark.slow
@pytest.mark.skipif(
    not _has("submitit"), reason="needs the 'slurm' extra (pip install 'v2g[slurm]': submitit)"
)
def test_submitit_local_gives_the_same_report(
    local_bench: dict[str, Any], three_scenes: list[BenchScene], tmp_path: Path
) -> None:
    ex = SubmititExecutor(folder=tmp_path / "submitit", cluster="local", time_min=10, poll_s=0.2)
    _bench(three_scenes, tmp_path / "out", ex, per_task=4)
    assert timing_free_reports(tmp_path / "out") == timing_free_reports(local_bench["out"])
    logs = list((tmp_path / "submitit").glob("*_log.out"))
    assert logs  # the jobs ran as submitit jobs (their own processes and logs)


@pytest.mark.slow
@pytest.mark.skipif(not _has("ray"), reason="needs the 'ray' extra (pip install 'v2g[ray]')")
def test_ray_local_gives_the_same_report(
    local_bench: dict[str, Any], three_scenes: list[BenchScene], tmp_path: Path
) -> None:
    _bench(three_scenes, tmp_path, RayExecutor(num_cpus=2), per_task=3)
    assert timing_free_reports(tmp_path) == timing_free_reports(local_bench["out"])


# -- resubmission -----------------------------------------------------------------------------------------------
def _dies_once(marker: str) -> str:
    """Kill its own process the first time (as a pre-empted or OOM-killed job), succeed the second."""
    m = Path(marker)
    if not m.exists():
        m.write_text("died")
        os._exit(9)
    return m.name


@pytest.mark.slow
def test_a_killed_job_is_resubmitted_and_finished_ones_are_not_redone(tmp_path: Path) -> None:
    jobs = [str(tmp_path / f"job{i}") for i in range(2)]
    (tmp_path / "job0").write_text("done before")  # job0 has finished: it never dies
    got = run_jobs(
        LocalExecutor(jobs=2, threads=1), _dies_once, jobs, retries=1, label=lambda j: Path(j).name
    )
    assert got == ["job0", "job1"]


class _Fake:
    """An in-process executor whose tasks fail as told, recording what it was given."""

    name = "fake"

    def __init__(self, lose_first: bool = False) -> None:
        self.batches: list[list[Any]] = []
        self.lose_first = lose_first

    def run_batch(self, fn: Any, tasks: Any) -> Any:
        self.batches.append(tasks)
        if self.lose_first and len(self.batches) == 1:
            return [(False, RuntimeError("node lost"))] * len(tasks)
        return [(True, fn(t)) for t in tasks]


def _job(x: int) -> int:
    if x < 0:
        raise ConfigError("negative: a check of the bench's own, never retried")
    return 2 * x


def test_run_jobs_chunks_retries_and_never_retries_own_errors() -> None:
    ex = _Fake(lose_first=True)
    assert run_jobs(ex, _job, [1, 2, 3], per_task=2) == [2, 4, 6]
    assert ex.batches == [[[1, 2], [3]], [[1, 2], [3]]]  # two tasks, both lost, both resubmitted
    ex = _Fake()
    with pytest.raises(BenchJobsFailed, match="-1: ConfigError: negative") as e:
        run_jobs(ex, _job, [5, -1], retries=3)
    assert len(ex.batches) == 1 and list(e.value.failures) == ["-1"]
    with pytest.raises(ConfigError, match="--retries"):
        run_jobs(ex, _job, [1], retries=-1)
    with pytest.raises(ConfigError, match="--jobs-per-task"):
        run_jobs(ex, _job, [1], per_task=0)
    with pytest.raises(ConfigError, match="--jobs"):
        LocalExecutor(jobs=0)


@pytest.mark.skipif(
    not _has("submitit"), reason="needs the 'slurm' extra (pip install 'v2g[slurm]': submitit)"
)
def test_submitit_slurm_script(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The sbatch script submitit would submit for our options (no Slurm here: its srun probe is stubbed)."""
    import submitit
    from submitit.slurm.slurm import _make_sbatch_string

    monkeypatch.setattr(submitit.SlurmExecutor, "affinity", classmethod(lambda cls: 2))
    ex = SubmititExecutor(
        folder=tmp_path, cluster="slurm", partition="gpu", gpus_per_job=1, cpus_per_job=8, mem_gb=32,
        time_min=120, array_parallelism=16, slurm_args={"account": "lab"},
    )  # fmt: skip
    params = ex.executor()._executor.parameters
    script = _make_sbatch_string(command="run", folder=str(tmp_path), map_count=40, **params)
    for line in (
        "#SBATCH --partition=gpu", "#SBATCH --gpus-per-node=1", "#SBATCH --cpus-per-task=8", "#SBATCH --mem=32GB",
        "#SBATCH --time=120", "#SBATCH --array=0-39%16", "#SBATCH --account=lab",
    ):  # fmt: skip
        assert line in script, line
    with pytest.raises(ConfigError, match="--time-min"):
        SubmititExecutor(folder=tmp_path, time_min=0)
    monkeypatch.setattr(submitit.SlurmExecutor, "affinity", classmethod(lambda cls: -1))  # no srun
    with pytest.raises(ConfigError, match="no Slurm on this machine"):
        SubmititExecutor(folder=tmp_path).executor()


# -- scenes -----------------------------------------------------------------------------------------------------
def test_scene_lines_and_files(tmp_path: Path) -> None:
    (tmp_path / "garden").mkdir()
    s = parse_scene_line(
        "garden downscale=4 views=3,6 tau=0.05 gt_points=pts.npy name=g1  # a comment", base=tmp_path
    )
    assert s == BenchScene("g1", tmp_path / "garden", 4.0, (3, 6), tmp_path / "pts.npy", 0.05)
    assert parse_scene_line("   # only a comment") is None
    seen: list[str] = []

    def resolve(name: str) -> Path:
        seen.append(name)
        return tmp_path / "garden"

    assert parse_scene_line("orbit", resolve=resolve, base=tmp_path) == BenchScene(
        "orbit", tmp_path / "garden"
    )
    assert seen == ["orbit"]
    f = tmp_path / "scenes.txt"
    f.write_text("# scenes\ngarden\n\norbit views=9\n")
    assert [x.label for x in read_scenes_file(f, resolve=resolve)] == ["garden", "orbit"]
    assert [x.label for x in scenes_from_data([str(tmp_path / "garden"), "orbit"], resolve=resolve)] == [
        "garden",
        "orbit",
    ]


@pytest.mark.parametrize(
    ("line", "match"),
    [
        ("garden scale=2", "KEY one of"),
        ("garden views=three", "expected numbers"),
        ("garden downscale=0", "downscale must be > 0"),
        ("garden name=a/b", "must be letters"),
        ("nowhere", "does not exist"),
    ],
)
def test_scene_line_errors(tmp_path: Path, line: str, match: str) -> None:
    (tmp_path / "garden").mkdir()
    with pytest.raises(ConfigError, match=match):
        parse_scene_line(line, base=tmp_path)


def test_scene_labels_must_be_distinct(tmp_path: Path) -> None:
    for d in ("x/garden", "y/garden"):
        (tmp_path / d).mkdir(parents=True)
    with pytest.raises(ConfigError, match="occur more than once"):
        scenes_from_data([str(tmp_path / "x/garden"), str(tmp_path / "y/garden")])
    empty = tmp_path / "empty.txt"
    empty.write_text("# nothing\n")
    with pytest.raises(ConfigError, match="names no scene"):
        read_scenes_file(empty)
    with pytest.raises(ConfigError, match="does not exist"):
        read_scenes_file(tmp_path / "missing.txt")


def test_cli_scene_and_executor_options(three_scenes: list[BenchScene], tmp_path: Path) -> None:
    import argparse

    from v2g.reference_pipelines.cli.bench import add_bench_parser, executor_from_args, settings_from_args

    parser = argparse.ArgumentParser()
    add_bench_parser(parser.add_subparsers(dest="command"))
    dirs = [str(s.data) for s in three_scenes]
    args = parser.parse_args(
        ["bench", "--data", *dirs, "--out", str(tmp_path), "--executor", "local", "--jobs", "2"]
    )
    s = settings_from_args(args)
    assert [x.label for x in s.scene_list()] == ["a", "b", "c"]
    assert s.for_scene(s.scene_list()[1]).out == tmp_path / "scenes" / "b"
    ex = executor_from_args(args, s.out)
    assert isinstance(ex, LocalExecutor) and ex.jobs == 2
    one = settings_from_args(parser.parse_args(["bench", "--data", dirs[0], "--out", str(tmp_path)]))
    assert one.scenes == [] and one.data == three_scenes[0].data  # one scene: the single-scene layout
    f = tmp_path / "scenes.txt"
    f.write_text(f"{dirs[0]} downscale=1 views=3\n{dirs[1]} name=second\n")
    fs = settings_from_args(parser.parse_args(["bench", "--scenes", str(f), "--views", "6"]))
    assert [x.label for x in fs.scene_list()] == ["a", "second"]
    per = fs.for_scene(fs.scene_list()[0])
    assert per.views == [3] and per.downscale == 1.0 and fs.for_scene(fs.scene_list()[1]).views == [6]
    slurm = parser.parse_args(
        ["bench", "--executor", "slurm", "--partition", "gpu", "--gpus-per-job", "1", "--time-min", "30",
         "--array-parallelism", "8"]
    )  # fmt: skip
    se = executor_from_args(slurm, tmp_path)
    assert isinstance(se, SubmititExecutor) and (se.partition, se.gpus_per_job, se.time_min) == ("gpu", 1, 30)
    assert se.array_parallelism == 8 and se.folder == tmp_path / "submitit"
    ray = executor_from_args(
        parser.parse_args(["bench", "--executor", "ray", "--ray-address", "auto"]), tmp_path
    )
    assert isinstance(ray, RayExecutor) and ray.address == "auto"
    with pytest.raises(ConfigError, match="not both"):
        settings_from_args(parser.parse_args(["bench", "--scenes", str(f), "--data", dirs[0]]))
