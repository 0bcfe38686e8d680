"""The run folder: the one on-disk format of a training run, written by ``train`` and the bench, read by ``render``
and ``eval``.

A run folder holds ``config.json`` (the pipeline config, the command's settings and the V2G config),
``checkpoint.pt`` (atomic), ``point_cloud.ply`` (standard 3DGS layout, the dataset's own frame), ``clips/`` (each
round's rendered and restored clips as mp4), ``log.jsonl`` (per-step records and events) and ``metrics.json`` (the
test views' scores, when the run finished).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from v2g.errors import ConfigError

from .gs.checkpoint import CHECKPOINT_NAME

__all__ = ["CONFIG_NAME", "METRICS_NAME", "RunFolder", "TrainedRun"]

CONFIG_NAME = "config.json"
METRICS_NAME = "metrics.json"


@dataclass
class TrainedRun:
    """A run rebuilt from its folder.

    Attributes:
        trainer: a :class:`~.gs.trainer.SceneTrainer` holding the last checkpoint's Gaussians.
        scene: the scene, normalised as in training; split: its split.
        config: the run's ``config.json``.
    """

    trainer: Any
    scene: Any
    split: Any
    config: dict[str, Any]


@dataclass(frozen=True)
class RunFolder:
    """One run folder (see the module docstring for what it holds)."""

    path: Path

    @property
    def config_path(self) -> Path:
        return self.path / CONFIG_NAME

    @property
    def checkpoint_path(self) -> Path:
        return self.path / CHECKPOINT_NAME

    @property
    def metrics_path(self) -> Path:
        return self.path / METRICS_NAME

    def read_config(self) -> dict[str, Any]:
        """The run's ``config.json``.

        Raises:
            ConfigError: the folder has none.
        """
        if not self.config_path.is_file():
            raise ConfigError(f"--run: {self.path} is not a run folder (no {CONFIG_NAME}).", actual=str(self.path))
        return dict(json.loads(self.config_path.read_text()))

    def load(self, data: Path, device: str = "cpu") -> TrainedRun:
        """Rebuild the run's trainer from its last checkpoint, with its scene and split read from ``data``.

        Raises:
            ConfigError: not a run folder (no config or checkpoint), or ``data`` lacks the run's training views.
        """
        from .config import PipelineConfig
        from .gs.checkpoint import load_checkpoint
        from .gs.gaussians import GaussianModel
        from .gs.trainer import SceneTrainer
        from .session import load_scene, make_device, make_renderer_for

        if not self.config_path.is_file() or not self.checkpoint_path.is_file():
            raise ConfigError(
                f"--run: {self.path} is not a run folder (needs {CONFIG_NAME} and {CHECKPOINT_NAME}).",
                actual=str(self.path),
            )
        config = self.read_config()
        settings = config["run"]
        scene, split = load_scene(Path(data), int(settings["views"]), float(settings["downscale"]))
        train_names = [scene.names[i] for i in split.train]
        if train_names != settings["train_names"]:
            raise ConfigError(
                f"--data: {data} does not have the training views the run was trained on "
                f"({settings['train_names']}).",
                expected=settings["train_names"],
                actual=train_names,
            )
        dev = make_device(device)
        cfg = PipelineConfig.from_dict(config["pipeline"])
        ck = load_checkpoint(self.checkpoint_path)["trainer"]
        model = GaussianModel(ck["params"], sh_degree=ck["sh_degree"])
        trainer = SceneTrainer(model, cfg, make_renderer_for(dev), ck["scene_extent"], dev)
        trainer.step = int(ck["step"])  # the SH degree in use at the end of training
        return TrainedRun(trainer, scene, split, config)
