"""G2V training on the tiny model: stages, trainable-only checkpoints and their size, faithful resume, rotation,
two real processes against one, and the launch configurations."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from v2g.reference_pipelines.g2v.checkpointing import checkpoint_dirs
from v2g.reference_pipelines.g2v.config import G2VConfig, G2VTrainConfig
from v2g.reference_pipelines.g2v.model import G2VModel
from v2g.reference_pipelines.g2v.tiny import tiny_transformer
from v2g.reference_pipelines.g2v.train import _parser, make_tiny_dataset, train

from v2g.errors import ConfigError, MissingWeightsError

safetensors = pytest.importorskip("safetensors")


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
        "--num-workers",
        "0",
        "--data-streams",
        "2",
        "--keep-last",
        "0",
        *extra,
    ]
    return _parser().parse_args(a)


def _tensors(path: Path) -> dict[str, torch.Tensor]:
    from safetensors.torch import load_file

    return load_file(str(path))


def _data_bytes(path: Path) -> int:
    """Bytes of tensor data in a safetensors file (the file less its 8-byte length and JSON header)."""
    with path.open("rb") as f:
        header = int.from_bytes(f.read(8), "little")
    return path.stat().st_size - 8 - header


@pytest.fixture
def open_init(tmp_path) -> Path:
    """A G2V checkpoint with opened gates, so one step moves every trainable parameter."""
    model = G2VModel(tiny_transformer(seed=0), G2VConfig.tiny())
    with torch.no_grad():
        for blk in model.transformer.transformer_blocks:
            for name in ("flow_gamma", "ref_gate", "alpha_local", "alpha_conf"):
                getattr(blk, name).fill_(0.3)
    path = tmp_path / "init.safetensors"
    model.save_g2v(path)
    return path


def test_checkpoints_hold_only_trainable_state(tmp_path) -> None:
    data = make_tiny_dataset(tmp_path / "data", n_clips=4).parent
    s = train(_args(tmp_path / "run", data, "--stage", "1", "--stage1-steps", "1"))
    ck = Path(s["checkpoints"][-1])
    probe = G2VModel(tiny_transformer(seed=0), G2VConfig.tiny())
    probe.set_stage(1)
    want = {n: p.numel() for n, p in probe.named_parameters() if p.requires_grad}
    params = _tensors(ck / "trainable.safetensors")
    assert set(params) == set(want) and all(v.dtype == torch.float32 for v in params.values())
    n = sum(want.values())
    assert _data_bytes(ck / "trainable.safetensors") == 4 * n  # FP32 master weights, nothing frozen
    assert _data_bytes(ck / "optimizer.safetensors") == 8 * n + 4 * len(want)  # AdamW moments + step counters
    state = json.loads((ck / "trainer.json").read_text())
    assert state["base"]["sha256"] == s["base"]["sha256"] and len(state["base"]["sha256"]) == 64
    total = sum(f.stat().st_size for f in ck.iterdir())
    base = sum(p.numel() for p in tiny_transformer(seed=0).parameters())
    print(
        f"tiny checkpoint: {total} bytes for {n} trainable parameters (frozen base: {base} parameters, not written)"
    )


def test_faithful_resume_and_rotation(tmp_path, open_init) -> None:
    data = make_tiny_dataset(tmp_path / "data", n_clips=4).parent  # 2 steps per epoch: resumes cross epochs
    extra = (
        "--init-g2v",
        str(open_init),
        "--effective-batch",
        "2",
        "--batch-per-device",
        "1",
        "--text-dropout",
        "0.5",
    )
    ref = train(_args(tmp_path / "a", data, *extra))
    assert (
        ref["step"] == 4
        and len(ref["losses"]) == 4
        and (ref["epoch"], ref["step_in_epoch"]) == (1, 2)
        and ref["gradient_checkpointing"]
    )
    final = _tensors(tmp_path / "a" / "checkpoints" / "step-000004" / "trainable.safetensors")
    for k in (1, 2):  # mid stage 1 and epoch 0 (optimiser state, data position); the stage and epoch boundary
        b = tmp_path / f"b{k}"
        shutil.copytree(tmp_path / "a" / "checkpoints" / f"step-{k:06d}", b / "checkpoints" / f"step-{k:06d}")
        res = train(_args(b, data, *extra, "--resume", "latest", "--keep-last", "1"))
        assert res["step"] == 4 and res["losses"] == pytest.approx(ref["losses"][k:], rel=1e-6)
        assert [c.name for c in checkpoint_dirs(b)] == ["step-000004"]  # --keep-last 1 rotated the rest away
        again = _tensors(b / "checkpoints" / "step-000004" / "trainable.safetensors")
        for name, v in final.items():
            torch.testing.assert_close(again[name], v, rtol=1e-6, atol=1e-8, msg=name)


def test_resume_refuses_a_different_run(tmp_path) -> None:
    data = make_tiny_dataset(tmp_path / "data", n_clips=4).parent
    train(_args(tmp_path / "r", data, "--stage", "1", "--stage1-steps", "1"))
    with pytest.raises(ConfigError, match="seed=0, this launch 5"):
        train(_args(tmp_path / "r", data, "--resume", "latest", "--seed", "5"))
    state = tmp_path / "r" / "checkpoints" / "step-000001" / "trainer.json"
    s = json.loads(state.read_text())
    s["base"]["sha256"] = "0" * 64
    state.write_text(json.dumps(s))
    with pytest.raises(ConfigError, match="pass the same --base"):
        train(_args(tmp_path / "r", data, "--resume", "latest"))


def test_two_processes_step_equals_one_process(tmp_path, open_init) -> None:
    """torchrun with gloo, two real ranks of one clip each, against one process with both clips."""
    data = make_tiny_dataset(tmp_path / "data", n_clips=4).parent
    common = [
        "--tiny",
        "--data",
        str(data),
        "--stage",
        "2",
        "--stage1-steps",
        "0",
        "--stage2-steps",
        "2",
        "--effective-batch",
        "2",
        "--checkpoint-every",
        "2",
        "--init-g2v",
        str(open_init),
        "--data-streams",
        "2",
        "--mixed-precision",
        "no",
        "--num-workers",
        "0",
        "--text-dropout",
        "0.5",
        "--log-clips",
    ]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--standalone",
            "--nproc_per_node",
            "2",
            "-m",
            "v2g.reference_pipelines.g2v.train",
            *common,
            "--batch-per-device",
            "1",
            "--output-dir",
            str(tmp_path / "ddp"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
        check=False,
    )
    assert r.returncode == 0, r.stderr[-4000:]
    ddp = json.loads([ln for ln in r.stdout.splitlines() if ln.startswith('{"checkpoints"')][-1])
    assert ddp["num_processes"] == 2 and "MULTI_CPU" in ddp["distributed_type"] and ddp["accumulation"] == 1
    logs = [
        [json.loads(ln) for ln in (tmp_path / "ddp" / "logs" / f"rank-{k}.jsonl").read_text().splitlines()]
        for k in (0, 1)
    ]
    assert all(len(lg) == 2 for lg in logs)  # both ranks ran, one clip per step each
    single = train(
        _parser().parse_args([*common, "--batch-per-device", "2", "--output-dir", str(tmp_path / "one")])
    )
    assert single["num_processes"] == 1
    one_log = [json.loads(ln) for ln in (tmp_path / "one" / "logs" / "rank-0.jsonl").read_text().splitlines()]
    for s in range(2):  # the same clips at each step
        assert sorted(logs[0][s]["clips"] + logs[1][s]["clips"]) == sorted(one_log[s]["clips"])
    assert ddp["losses"] == pytest.approx(single["losses"], rel=1e-5)  # averaged over ranks
    assert ddp["grad_norms"] == pytest.approx(single["grad_norms"], rel=1e-5)  # the all-reduced gradient
    a = _tensors(tmp_path / "ddp" / "checkpoints" / "step-000002" / "trainable.safetensors")
    b = _tensors(tmp_path / "one" / "checkpoints" / "step-000002" / "trainable.safetensors")
    start = G2VModel.read_checkpoint(open_init)[0]
    moved = 0
    for name, v in b.items():
        torch.testing.assert_close(a[name], v, rtol=1e-5, atol=1e-7, msg=name)
        moved += name in start and not torch.equal(start[name], v)
    assert moved > 0.9 * len([n for n in b if n in start])  # the comparison is over parameters that moved


def test_train_errors(tmp_path) -> None:
    data = make_tiny_dataset(tmp_path / "d", n_clips=2).parent
    with pytest.raises(MissingWeightsError, match="no resumable checkpoint"):
        train(_args(tmp_path / "r", data, "--resume", "latest"))
    with pytest.raises(ConfigError, match="not a multiple"):
        G2VTrainConfig(effective_batch=8, batch_per_device=3).accumulation_steps(1)
    with pytest.raises(ConfigError, match="mixed_precision"):
        G2VTrainConfig(mixed_precision="fp8")
    with pytest.raises(ConfigError, match="pass --data"):
        train(_parser().parse_args(["--output-dir", str(tmp_path / "q")]))
    with pytest.raises(ConfigError, match="--stage both switches optimisers"):
        train(_args(tmp_path / "ds", data, "--deepspeed"))
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="no CUDA GPU is visible"):
            train(_args(tmp_path / "ds", data, "--deepspeed", "--stage", "1"))
    with pytest.raises(ConfigError, match="G2VConfig JSON file"):
        train(
            _parser().parse_args(
                [
                    "--output-dir",
                    str(tmp_path / "x"),
                    "--data",
                    str(data),
                    "--base",
                    str(tmp_path),
                    "--g2v-config",
                    "nope",
                    "--mixed-precision",
                    "no",
                ]
            )
        )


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
    assert c.text_dropout == 0.1 and c.gradient_checkpointing and c.mixed_precision == "bf16"
    assert [c.lr_factor(s) for s in (0, 4, 9, 10, 5000)] == [0.1, 0.5, 1.0, 1.0, 1.0]
    assert c.accumulation_steps(2) == 4 and c.stage_of_step(1999) == 1 and c.stage_of_step(2000) == 2


def test_accelerate_launch_tiny(tmp_path) -> None:
    exe = Path(sys.executable).with_name("accelerate")
    if not exe.exists():
        pytest.skip("the accelerate CLI is not installed beside this Python")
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
        env=dict(os.environ, OMP_NUM_THREADS="1"),
        check=False,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["step"] == 2 and Path(summary["stage2_weights"]).is_file()
