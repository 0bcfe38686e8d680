"""The run folder: the one on-disk format of a training run, written by ``train`` and the bench, read by ``render``
and ``eval``.

A run folder holds ``config.json`` (the pipeline config, the command's settings and the V2G config),
``checkpoint.pt`` (atomic), ``point_cloud.ply`` (standard 3DGS layout, the dataset's own frame), ``clips/`` (each
round's rendered and restored clips as mp4), ``log.jsonl`` (per-step records and events) and ``metrics.json`` (the
test views' scores, when the run finished).

``config.json`` is ``{"pipeline": PipelineConfig.to_dict(), "run": settings, "v2g": V2GConfig.to_dict() or None}``;
``settings`` holds at least ``data``, ``views``, ``downscale``, ``train_names`` and ``test_names`` (what
:meth:`RunFolder.load` needs to rebuild the run; ``render`` and ``eval`` take the scene folder from ``data`` when
``--data`` is not given) and the labels ``restorer`` and ``no_v2g``; ``bi-flowgs train --config`` and ``--resume``
read the run options back from it (``cli/resolve.py``).

A fresh run refuses a folder that holds another run's files (pass ``--resume`` to continue that run, or choose a new
folder); every start removes the temporary files that a killed write left behind (``.*.tmp``).
"""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from v2g.errors import ConfigError

from .gs.checkpoint import CHECKPOINT_NAME, atomic_write_text

__all__ = ["CONFIG_NAME", "METRICS_NAME", "RUN_FILES", "RunFolder", "TrainedRun"]

CONFIG_NAME = "config.json"
METRICS_NAME = "metrics.json"
LOG_NAME = "log.jsonl"
#: The files and folders of a run (a folder holding any of them holds a run).
RUN_FILES = (CONFIG_NAME, CHECKPOINT_NAME, METRICS_NAME, LOG_NAME, "point_cloud.ply", "clips")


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
            raise ConfigError(
                f"--run: {self.path} is not a run folder (no {CONFIG_NAME}).", actual=str(self.path)
            )
        return dict(json.loads(self.config_path.read_text()))

    def start(self, config: dict[str, Any], *, resume: bool) -> None:
        """Create (or check) the folder for a run of ``config`` and write its ``config.json``.

        Raises:
            ConfigError: the path is a file or cannot be written; a fresh run in a folder holding another run's
                files; ``resume`` with a ``config.json`` of other settings.
        """
        if self.path.exists() and not self.path.is_dir():
            raise ConfigError(
                f"--out: {self.path} is a file, not a folder; choose a folder for the run.",
                actual=str(self.path),
            )
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise ConfigError(
                f"--out: cannot create the run folder {self.path} ({e.strerror}); choose a writable folder.",
                actual=str(self.path),
            ) from e
        held = sorted(n for n in RUN_FILES if (self.path / n).exists())
        if not resume and held:
            raise ConfigError(
                f"--out: {self.path} already holds a run ({', '.join(held)}); pass --resume to continue "
                "it, or choose a new or empty folder.",
                actual=str(self.path),
            )
        if resume and self.config_path.is_file():
            old = self.read_config()
            if old != json.loads(json.dumps(config)):
                raise ConfigError(
                    f"--resume: {self.config_path} was written with other settings; resume with the "
                    "same options or start a new --out folder.",
                    expected=old.get("run"),
                    actual=config.get("run"),
                )
        self.remove_orphans()
        self.write_json(CONFIG_NAME, config)

    def clear(self) -> None:
        """Delete the run's files (:data:`RUN_FILES`): the bench's way of starting a run of other settings anew."""
        import shutil

        for name in RUN_FILES:
            p = self.path / name
            if p.is_dir():
                shutil.rmtree(p)
            else:
                p.unlink(missing_ok=True)

    def remove_orphans(self) -> list[Path]:
        """Delete the temporary files of writes a kill interrupted (``.*.tmp`` here and in ``clips/``)."""
        found = [p for d in (self.path, self.path / "clips") if d.is_dir() for p in d.glob(".*.tmp")]
        for p in found:
            p.unlink(missing_ok=True)
        if found:
            warnings.warn(
                f"{self.path}: removed {len(found)} temporary file(s) left by an interrupted write.",
                RuntimeWarning,
                stacklevel=2,
            )
        return found

    def write_json(self, name: str, payload: dict[str, Any]) -> None:
        """Write ``name`` (``config.json``, ``metrics.json``) atomically.

        Raises:
            ConfigError: the folder cannot be written (read-only, full disk).
        """
        try:
            atomic_write_text(self.path / name, json.dumps(payload, indent=1, default=str))
        except OSError as e:
            raise ConfigError(
                f"--out: cannot write {self.path / name} ({e.strerror}); free space or choose a "
                "writable folder.",
                actual=str(self.path),
            ) from e

    def read_metrics(self) -> dict[str, Any] | None:
        """The run's ``metrics.json``, or None before the run finished."""
        if not self.metrics_path.is_file():
            return None
        return dict(json.loads(self.metrics_path.read_text()))

    def load(self, data: Path | None = None, device: str = "cpu") -> TrainedRun:
        """Rebuild the run's trainer from its last checkpoint, with its scene and split read from ``data``.

        Args:
            data: the scene folder; None: the one the run recorded (``config.json``'s ``run.data``).
            device: ``cpu`` or ``cuda``.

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
        if data is None:
            if not settings.get("data"):
                raise ConfigError(
                    f"--data: {self.config_path} records no scene folder; pass --data DIR.",
                    expected="--data DIR",
                )
            data = Path(settings["data"])
        scene, split = load_scene(
            Path(data),
            int(settings["views"]),
            float(settings["downscale"]),
            depth_scale=settings.get("depth_scale"),
        )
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
        sky = ck.get("sky")
        sky_up = None if sky is None else sky["map"]["basis"][2]
        trainer = SceneTrainer(model, cfg, make_renderer_for(dev), ck["scene_extent"], dev, sky_up=sky_up)
        if sky is not None:
            trainer.load_sky(sky)
        trainer.step = int(ck["step"])  # the SH degree in use at the end of training
        return TrainedRun(trainer, scene, split, config)
