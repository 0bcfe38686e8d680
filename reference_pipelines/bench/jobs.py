"""A bench as pure jobs: one (scene, views, seed, method) run each, plain picklable data, cached by its key.

The driver (:func:`~.suite.run_bench`) loads every scene and view setting once (:meth:`SceneSetup.load`),
computes each run's cache key (:func:`~.runner.run_key`), and hands only the jobs without a finished run to an
executor (:mod:`.executors`). A job (:func:`run_job`) loads its scene again wherever it runs, recomputes the key
and refuses to train when it differs from the driver's (another code version or other data on that machine),
then trains and writes ``result.pt`` into its run folder. Running a job twice, or after it was killed, is
harmless: a finished run is returned from its cache and an unfinished one starts again from scratch.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from v2g.errors import ConfigError

from ..config import PipelineConfig
from ..evaluate.fscore import FScoreReference, fscore_reference
from ..evaluate.views import EvalScene
from ..session import load_scene, make_device, make_renderer_for, make_restorer_for
from .methods import MethodSpec
from .runner import run_key, run_method, stderr_progress

__all__ = ["BenchJob", "SceneContext", "SceneSetup", "restorer_factory", "run_job"]


def restorer_factory(scene: Any) -> Any:
    """``name -> Restorer`` for one scene (its own oracle from its ``scene.json``)."""
    return lambda name: make_restorer_for(name, None, scene)


@dataclass(frozen=True)
class SceneSetup:
    """What loads one scene at one view setting, as plain data.

    Attributes:
        label: the scene's name in the bench; data: its folder; views: training views; downscale: image
        downscale; gt_points, tau, fscore, fscore_icp: the F-score reference (see :class:`~.suite.BenchSettings`).
    """

    label: str
    data: Path
    views: int
    downscale: float
    gt_points: Path | None = None
    tau: float | None = None
    fscore: bool = True
    fscore_icp: str = "auto"

    def load(self) -> SceneContext:
        """Read and normalise the scene, its split, the test views and the F-score reference."""
        scene, split = load_scene(Path(self.data), self.views, self.downscale)
        reference: FScoreReference | str = (
            fscore_reference(scene, gt_points=self.gt_points, tau=self.tau, icp=self.fscore_icp)
            if self.fscore
            else "not computed (--no-fscore)"
        )
        return SceneContext(self, scene, split, EvalScene.from_scene(scene, split.test), reference)


@dataclass
class SceneContext:
    """A loaded :class:`SceneSetup`: the normalised scene, its split, the test views and the F-score reference
    (or the sentence saying why there is none)."""

    setup: SceneSetup
    scene: Any
    split: Any
    ev: EvalScene
    reference: FScoreReference | str

    @property
    def fscore_reference(self) -> FScoreReference | None:
        return None if isinstance(self.reference, str) else self.reference

    def key(
        self, method: MethodSpec, seed: int, base_config: PipelineConfig, degrade: float, eval_every: int
    ) -> dict[str, Any]:
        """The cache key of one run on this scene (:func:`~.runner.run_key`)."""
        s = self.split
        return run_key(
            method, self.scene, s.train, s.test, base_config, seed, degrade, eval_every, self.fscore_reference
        )


@dataclass(frozen=True)
class BenchJob:
    """One run of a bench: everything it needs, as plain data (executors pickle it to other processes/nodes).

    Attributes:
        setup: the scene and view setting.
        seed: the seed; method: the method.
        base_config: ``PipelineConfig.to_dict()`` shared by every method of the bench.
        degrade: the level of the method's artefact families; eval_every: the curve interval (resolved).
        device: ``cpu`` or ``cuda``.
        out_dir: the run folder (``result.pt`` is the cache).
        key: the cache key the driver computed; the job refuses to train under another one.
        threads: torch CPU threads in the job's process (None: leave as is).
        verbose: print progress lines to stderr.
    """

    setup: SceneSetup
    seed: int
    method: MethodSpec
    base_config: dict[str, Any]
    degrade: float
    eval_every: int
    device: str
    out_dir: Path
    key: dict[str, Any]
    threads: int | None = None
    verbose: bool = False

    @property
    def label(self) -> str:
        return f"{self.setup.label}/{self.setup.views}views/seed{self.seed}/{self.method.name}"


def run_job(job: BenchJob) -> dict[str, Any]:
    """Run one bench job where it is called (this process, a worker, a Slurm node, a Ray worker).

    Returns:
        ``{"job": label, "run": run folder, "seconds": wall time of the call}``.

    Raises:
        ConfigError: the key computed here differs from the driver's (the differing entries are named).
    """
    t0 = time.perf_counter()
    if job.threads is not None:
        torch.set_num_threads(int(job.threads))
    ctx = job.setup.load()
    cfg = PipelineConfig.from_dict(job.base_config)
    key = ctx.key(job.method, job.seed, cfg, job.degrade, job.eval_every)
    if key != job.key:
        diff = sorted(k for k in key if job.key.get(k) != key[k])
        raise ConfigError(
            f"bench job {job.label}: this process computes another cache key than the bench driver (entries "
            f"{diff} differ): another code version or other data at {job.setup.data} here. Install the same "
            "version and data on every node."
        )
    device = make_device(job.device)
    run_method(
        job.method,
        ctx.scene,
        ctx.split.train,
        ctx.ev,
        ctx.split.test,
        cfg,
        job.seed,
        Path(job.out_dir),
        make_restorer=restorer_factory(ctx.scene),
        degrade_level=job.degrade,
        renderer=make_renderer_for(device),
        device=device,
        eval_every=job.eval_every,
        progress=stderr_progress if job.verbose else None,
        tag=f"[bench {job.label}]",
        fscore_reference=ctx.fscore_reference,
        downscale=job.setup.downscale,
    )
    return {"job": job.label, "run": str(job.out_dir), "seconds": time.perf_counter() - t0}
