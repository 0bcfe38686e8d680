"""The bi-flowgs command line: argument errors name the option or path; train then render writes the documented
outputs."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from v2g.reference_pipelines.cli import build_parser, main

from ..helpers import train_argv as _train


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["--views", "0"], "--views: expected at least 1 training view, got 0"),
        (["--degrade", "-1"], "--degrade: expected a level in [0, 1]"),
        (["--degrade", "5"], "--degrade: expected a level in [0, 1]"),
        (["--degrade", "1e6"], "--degrade: expected a level in [0, 1]"),
        (["--degrade", "inf"], "--degrade: expected a level in [0, 1]"),
        (["--downscale", "1000"], "--downscale: expected a factor in [1, 32]"),
        (["--downscale", "0.5"], "--downscale: expected a factor in [1, 32]"),
        (["--threads", "0"], "--threads: expected at least 1 thread"),
        (["--threads", "-2"], "--threads: expected at least 1 thread"),
        (["--seed", "123456789012345678901"], "--seed: expected an integer in [0, 2**32 - 1"),
        (["--seed", "-1"], "--seed: expected an integer in [0, 2**32 - 1"),
        (["--oracle", "a.b:c"], "--oracle is only used with --restorer oracle"),
        (["--restorer", "nonsense"], "unknown restorer 'nonsense'"),
        (["--iterations", "2"], "expected at least 3 iterations"),
    ],
)
def test_bad_train_options(
    tiny_scene_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], match: str
) -> None:
    assert main(_train(tiny_scene_dir, tmp_path / "run") + args) == 2
    err = capsys.readouterr().err
    assert match in err and err.count("\n") == 1  # one line on stderr
    assert not (tmp_path / "run").exists()  # checked before anything is written


def test_missing_data_folder_and_oracle(
    tmp_path: Path, tiny_scene_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(_train(tmp_path / "nowhere", tmp_path / "run")) == 2
    assert f"--data: the scene folder {tmp_path / 'nowhere'} does not exist" in capsys.readouterr().err
    assert main(_train(tiny_scene_dir, tmp_path / "run") + ["--restorer", "oracle"]) == 2
    assert "--restorer oracle needs --oracle MODULE:CALLABLE" in capsys.readouterr().err


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the message shown when CUDA is missing")
def test_cuda_without_cuda(tiny_scene_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(_train(tiny_scene_dir, tmp_path / "run") + ["--device", "cuda"]) == 2
    assert "--device cuda: no CUDA device is available" in capsys.readouterr().err


def test_usage_errors_exit_2() -> None:
    for argv in ([], ["fly"], ["train", "--views", "3"], ["render", "--run", "x"]):
        with pytest.raises(SystemExit) as e:
            build_parser().parse_args(argv)
        assert e.value.code == 2


def test_train_then_render(tiny_scene_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    assert main(_train(tiny_scene_dir, run)) == 0
    metrics = json.loads((run / "metrics.json").read_text())
    assert {"psnr", "ssim", "depth_abs_rel", "depth_coverage"} <= set(metrics) and metrics[
        "restorer"
    ] == "none"
    config = json.loads((run / "config.json").read_text())
    assert config["run"]["train_names"] and config["pipeline"]["loop"]["use_v2g"] is True
    assert {p.name for p in run.iterdir()} >= {
        "config.json",
        "checkpoint.pt",
        "point_cloud.ply",
        "clips",
        "log.jsonl",
        "metrics.json",
    }
    capsys.readouterr()
    # the same folder again: refused without --resume, and --resume with other settings is refused too
    assert main(_train(tiny_scene_dir, run)) == 2
    assert "already holds a run" in capsys.readouterr().err
    assert main(_train(tiny_scene_dir, run, "--resume", "--seed", "1")) == 2
    assert "written with other settings" in capsys.readouterr().err
    assert main(_train(tiny_scene_dir, run, "--resume")) == 0  # finished: resuming is a no-op

    out = tmp_path / "renders"
    assert (
        main(
            [
                "render",
                "--run",
                str(run),
                "--data",
                str(tiny_scene_dir),
                "--split",
                "test",
                "--out",
                str(out),
                "--frames",
                "6",
            ]
        )
        == 0
    )
    test_stems = sorted(Path(n).stem for n in config["run"]["test_names"])
    assert sorted(p.stem for p in (out / "rgb").glob("*.png")) == test_stems
    for sub in (
        "depth",
        "depth_error",
        "gt/rgb",
        "gt/depth",
    ):  # colour-mapped depth, error maps, ground truth
        assert sorted(p.stem for p in (out / sub).glob("*.png")) == test_stems, sub
    assert (
        main(
            [
                "render",
                "--run",
                str(run),
                "--data",
                str(tiny_scene_dir),
                "--split",
                "train",
                "--out",
                str(out),
                "--frames",
                "6",
            ]
        )
        == 0
    )
    for stem in sorted(Path(n).stem for n in config["run"]["train_names"]):
        depth = np.load(out / "depth" / f"{stem}.npy")
        alpha = np.load(out / "alpha" / f"{stem}.npy")
        assert depth.dtype == np.float32 and depth.shape == (24, 32) and alpha.shape == (24, 32)
        assert cv2.imread(str(out / "rgb" / f"{stem}.png")).shape == (24, 32, 3)
        # depth is in the dataset's own units (the run normalised the scene internally)
        gt = np.load(tiny_scene_dir / "depth_gt" / f"{stem}.npy")
        both = (gt > 0) & (alpha > 0.2) & (depth > 0)
        assert both.mean() > 0.3
        assert 0.8 < float(np.median(depth[both] / gt[both])) < 1.25
    from v2g.reference_pipelines.viz.video import read_video

    frames, meta = read_video(out / "trajectory.mp4")
    assert "h264" in meta["codec"] and frames.shape == (6, 24, 32, 3)
    assert (
        main(["render", "--run", str(tmp_path / "none"), "--data", str(tiny_scene_dir), "--out", str(out)])
        == 2
    )
    assert "is not a run folder" in capsys.readouterr().err


def test_classical_restorer_with_degrade_is_labelled(tiny_scene_dir: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    assert main(_train(tiny_scene_dir, run) + ["--restorer", "classical", "--degrade", "0.3"]) == 0
    records = [json.loads(ln) for ln in (run / "log.jsonl").read_text().splitlines()]
    events = [e for e in records if e.get("event") == "restored"]
    assert [e["round"] for e in events] == [0, 1]
    for e in events:
        assert e["restorer"] == "classical" and e["oracle"] is False and e["degrade"]["level"] == 0.3
        assert e["clips"] == 2  # GSFixer-style clips between the 3 training views
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["restorer"] == "classical" and metrics["degrade"] == 0.3 and metrics["oracle"] is False


def test_g2v_restorer_without_weights_names_the_flags(
    tiny_scene_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert (
        main(
            _train(tiny_scene_dir, tmp_path / "run")
            + ["--restorer", "g2v", "--g2v-weights", str(tmp_path / "missing.safetensors")]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "missing local weights" in err and "--g2v-weights" in err


def test_eval_and_bench_are_subcommands(
    tiny_scene_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = build_parser().parse_args(["bench", "--views", "3", "--seeds", "2"])
    assert args.command == "bench" and args.views == [3] and args.seeds == 2
    assert main(["eval", "--run", str(tmp_path / "no-run"), "--data", str(tiny_scene_dir)]) == 2
    assert "no-run" in capsys.readouterr().err


def test_unknown_artefact_family(
    tiny_scene_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(_train(tiny_scene_dir, tmp_path / "run") + ["--degrade", "0.5", "--families", "sparkle"]) == 2
    assert "unknown artefact families ['sparkle']" in capsys.readouterr().err
    from v2g.reference_pipelines.session import families

    assert families(None) == "motion" and families(["all"])[0] == "texture"
    assert families(["texture", "blur"]) == ("texture", "blur")


def test_out_is_a_file_or_holds_another_run(
    tiny_scene_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "file").write_text("x")
    assert main(_train(tiny_scene_dir, tmp_path / "file")) == 2
    assert "--out:" in capsys.readouterr().err and (tmp_path / "file").read_text() == "x"
    other = tmp_path / "other"
    other.mkdir()
    (other / "log.jsonl").write_text('{"step": 0}\n')  # another run's log, no checkpoint
    assert main(_train(tiny_scene_dir, other)) == 2
    assert "already holds a run (log.jsonl)" in capsys.readouterr().err
    assert (other / "log.jsonl").read_text() == '{"step": 0}\n'  # never appended to


def test_unwritable_run_folder_is_one_clear_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A full disk (or a read-only one) while writing a run file: a ConfigError naming the folder and the fix."""
    import errno

    from v2g.reference_pipelines import runs

    from v2g.errors import ConfigError

    def full(path: Path, text: str) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(runs, "atomic_write_text", full)
    with pytest.raises(
        ConfigError, match=r"--out: cannot write .*config.json \(No space left on device\); free space"
    ):
        runs.RunFolder(tmp_path / "run").start({"run": {}}, resume=False)


def test_resume_cases(tiny_scene_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Orphaned temp files go on start; a torn last log line is dropped; a finished run keeps its timing; a
    truncated or empty checkpoint is refused with the fix; a folder killed before its first checkpoint restarts."""
    run = tmp_path / "run"
    run.mkdir()
    (run / ".checkpoint.pt.abc.tmp").write_bytes(
        b"\0" * 100
    )  # a kill during a checkpoint write, before any run
    assert main(_train(tiny_scene_dir, run)) == 0
    assert not list(run.glob(".*.tmp"))
    first = json.loads((run / "metrics.json").read_text())
    with open(run / "log.jsonl", "a", encoding="utf-8") as f:
        f.write('{"step": 11, "loss": 0.')  # torn by a kill mid-write
    (run / ".checkpoint.pt.def.tmp").write_bytes(b"\0")
    capsys.readouterr()
    with pytest.warns(RuntimeWarning):
        assert main(_train(tiny_scene_dir, run, "--resume")) == 0
    for line in (run / "log.jsonl").read_text().splitlines():
        json.loads(line)
    assert not list(run.glob(".*.tmp"))
    again = json.loads((run / "metrics.json").read_text())
    assert again["seconds"] >= first["seconds"] and again["psnr"] == first["psnr"]
    ck = run / "checkpoint.pt"
    for damaged in (ck.read_bytes()[: ck.stat().st_size // 2], b""):
        ck.write_bytes(damaged)
        assert main(_train(tiny_scene_dir, run, "--resume")) == 2
        err = capsys.readouterr().err
        assert "is damaged" in err and "delete it to restart" in err and err.count("\n") == 1
    early = tmp_path / "early"  # killed before its first checkpoint: --resume starts it anew
    early.mkdir()
    (early / "log.jsonl").write_text('{"step": 0}\n{"step": 1}\n')
    assert main(_train(tiny_scene_dir, early, "--resume")) == 0
    records = [json.loads(ln) for ln in (early / "log.jsonl").read_text().splitlines()]
    assert "loss" in records[0] and {"step": 1} not in records  # the old log went, not appended to
