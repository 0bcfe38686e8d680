"""The --tiny two-stage training run through accelerate on CPU: stages, checkpoints, resume."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from v2g.reference_pipelines.g2v.config import G2VTrainConfig
from v2g.reference_pipelines.g2v.data import G2VClipDataset, write_clip
from v2g.reference_pipelines.g2v.model import G2VModel
from v2g.reference_pipelines.g2v.train import _parser, make_tiny_dataset, train

from v2g.errors import ConfigError, MissingWeightsError


def _args(out: Path, data: Path, *extra: str):
    a = [
        "--tiny",
        "--output-dir",
        str(out),
        "--data",
        str(data),
        "--stage1-steps",
        "2",
        "--stage2-steps",
        "2",
        "--effective-batch",
        "2",
        "--checkpoint-every",
        "1",
        "--mixed-precision",
        "no",
        *extra,
    ]
    return _parser().parse_args(a)


def test_two_stages_checkpoints_and_resume(tmp_path) -> None:
    data = make_tiny_dataset(tmp_path / "data", n_clips=2).parent
    out = tmp_path / "run"
    s1 = train(_args(out, data, "--stage", "1"))
    assert s1["step"] == 2 and [s["stage"] for s in s1["stages"]] == [1]
    assert all(torch.isfinite(torch.tensor(s1["losses"])))
    assert (out / "checkpoints" / "step-000002" / "g2v_trainer.json").is_file()
    sd1, _, meta = G2VModel.read_checkpoint(out / "g2v-stage1.safetensors")
    assert meta["stage"] == "1" and not any(".attn1." in k for k in sd1)
    gates = [v for k, v in sd1.items() if k.endswith("flow_gamma")]
    assert gates and all(g.abs().sum() > 0 for g in gates)  # stage 1 moved the zero-initialised gates
    # resume from the end of stage 1: only stage 2 runs, from step 2
    s2 = train(_args(out, data, "--resume", "latest"))
    assert s2["step"] == 4 and [s["stage"] for s in s2["stages"]] == [2]
    assert s2["stages"][0]["groups"]["backbone"] > 0
    sd2, _, meta2 = G2VModel.read_checkpoint(out / "g2v.safetensors")
    assert meta2["stage"] == "2" and any(".attn1." in k for k in sd2)
    # resume in the middle of stage 2 (optimizer + scheduler state restored)
    s3 = train(_args(out, data, "--resume", str(out / "checkpoints" / "step-000003")))
    assert s3["step"] == 4 and len(s3["losses"]) == 1


def test_train_errors(tmp_path) -> None:
    with pytest.raises(MissingWeightsError, match="no resumable checkpoint"):
        train(
            _args(tmp_path / "r", make_tiny_dataset(tmp_path / "d", n_clips=2).parent, "--resume", "latest")
        )
    with pytest.raises(MissingWeightsError, match="no index.json"):
        G2VClipDataset(tmp_path / "empty")
    with pytest.raises(ConfigError, match="not a multiple"):
        G2VTrainConfig(effective_batch=8, batch_per_device=3).accumulation_steps(1)
    with pytest.raises(ConfigError, match="mixed_precision"):
        G2VTrainConfig(mixed_precision="fp8")
    from v2g.errors import ShapeError

    with pytest.raises(ShapeError, match="lacks"):
        write_clip(tmp_path, "x", {"cond": torch.zeros(1)}, {})
    a = _parser().parse_args(["--output-dir", str(tmp_path / "q")])
    with pytest.raises(ConfigError, match="pass --data"):
        train(a)


def test_recipe_numbers() -> None:
    c = G2VTrainConfig()
    assert (c.stage1_steps, c.stage2_steps, c.lr, c.lr_gate, c.warmup_steps, c.effective_batch) == (
        2000,
        8000,
        2e-5,
        1e-4,
        10,
        8,
    )
    assert [c.lr_factor(s) for s in (0, 4, 9, 10, 5000)] == [0.1, 0.5, 1.0, 1.0, 1.0]
    assert c.accumulation_steps(2) == 4 and c.stage_of_step(1999) == 1 and c.stage_of_step(2000) == 2


def test_accelerate_launch_tiny(tmp_path) -> None:
    exe = Path(sys.executable).with_name("accelerate")
    if not exe.exists():
        pytest.skip("the accelerate CLI is not installed beside this Python")
    env = dict(os.environ, OMP_NUM_THREADS="1")
    r = subprocess.run(
        [
            str(exe),
            "launch",
            "--cpu",
            "--num_processes",
            "1",
            "--num_machines",
            "1",
            "--mixed_precision",
            "no",
            "--dynamo_backend",
            "no",
            "-m",
            "v2g.reference_pipelines.g2v.train",
            "--tiny",
            "--output-dir",
            str(tmp_path / "run"),
            "--stage1-steps",
            "1",
            "--stage2-steps",
            "1",
            "--mixed-precision",
            "bf16",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
        check=False,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["step"] == 2 and Path(summary["stage2_weights"]).is_file()


def test_shipped_launch_configs_parse() -> None:
    import yaml
    from v2g.reference_pipelines.g2v import configs

    root = Path(configs.__file__).parent
    ddp = yaml.safe_load((root / "accelerate_ddp.yaml").read_text())
    ds = yaml.safe_load((root / "accelerate_deepspeed_zero2.yaml").read_text())
    z2 = json.loads((root / "deepspeed_zero2.json").read_text())
    assert ddp["distributed_type"] == "MULTI_GPU" and ddp["mixed_precision"] == "bf16"
    assert ds["distributed_type"] == "DEEPSPEED" and z2["zero_optimization"]["stage"] == 2
    n = ds["num_processes"] * z2["train_micro_batch_size_per_gpu"] * z2["gradient_accumulation_steps"]
    assert n == G2VTrainConfig().effective_batch
