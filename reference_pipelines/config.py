"""The one configuration of the reference Bi-FlowGS pipeline (sparse-view 3DGS + restorer + V2G co-refinement).

Every default is the paper's setting (which is the standard 3DGS recipe of Kerbl et al. 2023 for the Gaussians, and
the V2G numbers of appendix B) scaled to what a CPU run can afford; they are the same on every scene and were never
tuned to the embedded demo scene. ``docs/pipeline.md`` has the table that maps each default to its GPU original.

The configuration nests one dataclass per concern (initialisation, optimiser, density control, co-refinement loop)
under :class:`PipelineConfig`; ``to_dict``/``from_dict`` round-trip it through JSON for the run folder's
``config.json``. The V2G regularizer's own settings stay in :class:`v2g.V2GConfig` (paper defaults); the pipeline only
decides whether V2G is on.

Two presets (:data:`PRESETS`, ``bi-flowgs train --preset cpu|paper``): :meth:`PipelineConfig.cpu` is the dataclass
defaults (the CPU budget); :meth:`PipelineConfig.paper` is the GPU original of every CPU-scaled value (the table in
``docs/pipeline.md``), with full-resolution images.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from v2g.errors import ConfigError

MIN_REFINE_EVERY = 10
"""Rescaled schedules (:meth:`PipelineConfig.set_total_iterations`) keep at least this many steps between growths."""
MIN_RESET_EVERY = 200
"""Rescaled schedules drop opacity resets that would come more often than this."""

PAPER_MAX_GAUSSIANS = 6_000_000
"""The paper preset's ``densify.max_gaussians`` and ``init.max_points``: 3DGS has no cap; this one only guards memory
(about 1.5 GB of parameters and Adam moments at SH degree 3), above the 1-6 M Gaussians 3DGS reaches on its scenes."""

__all__ = [
    "PAPER_MAX_GAUSSIANS",
    "PRESETS",
    "DensifyConfig",
    "InitConfig",
    "LoopConfig",
    "OptimConfig",
    "PipelineConfig",
    "Preset",
    "lambda_pseudo",
]


@dataclass
class InitConfig:
    """How the Gaussians start.

    Attributes:
        method: ``"sfm-train"`` (default): SfM points whose track contains at least ``min_views`` of the training
            views, the sparse-view-honest choice; ``"sfm-all"``: the full SfM cloud (leaks geometry triangulated from
            the held-out test views: reported results must say so); ``"random"``: uniform points in a cube of
            half-size ``random_extent`` x the scene extent around the camera centroid (gsplat's random init).
        min_views: training views a point's track needs for ``"sfm-train"``.
        min_points: below this many usable SfM points, ``"sfm-train"``/``"sfm-all"`` fall back to ``"random"``.
        max_points: points kept at most (a seeded random subset): bounds the CPU cost of the first steps.
        random_points: the number of random points (gsplat uses 100k on GPU).
        random_extent: the half-size of the random cube in scene extents (gsplat: 3.0).
        opacity: initial opacity (3DGS: 0.1).
        knn: neighbours for the initial scale (3DGS: 3; the scale is the RMS distance to them).
        scale_min: lower clamp of the initial scale, a fraction of the scene extent.
        scale_max: upper clamp of the initial scale, a fraction of the scene extent (= the 3D pruning threshold, so no
            Gaussian starts "too big"; unclamped kNN scales over sparse points make the CPU rasterizer ~10x slower).
    """

    method: str = "sfm-train"
    min_views: int = 2
    min_points: int = 100
    max_points: int = 20_000
    random_points: int = 10_000
    random_extent: float = 3.0
    opacity: float = 0.1
    knn: int = 3
    scale_min: float = 1e-4
    scale_max: float = 0.1


@dataclass
class OptimConfig:
    """Adam per parameter group, the 3DGS learning rates (gsplat ``simple_trainer`` / graphdeco defaults).

    Attributes:
        means_lr_init: position lr at step 0, multiplied by the scene extent (3DGS: 1.6e-4).
        means_lr_final: position lr at the last step, multiplied by the scene extent (3DGS: 1.6e-6); the lr decays
            exponentially (log-linearly) between the two over the whole run.
        scales_lr: lr of the log scales (3DGS: 5e-3).
        quats_lr: lr of the quaternions (3DGS: 1e-3).
        opacities_lr: lr of the opacity logits (3DGS: 5e-2).
        sh0_lr: lr of the DC SH coefficients (3DGS: 2.5e-3).
        shN_lr: lr of the higher SH coefficients (3DGS: 2.5e-3 / 20).
        eps: Adam epsilon (3DGS: 1e-15).
        sh_degree: the largest SH degree (3DGS: 3).
        sh_degree_every: the active SH degree grows by one every this many steps (3DGS: 1000 of 30k; here 1/20 of
            that, like the whole schedule).
    """

    means_lr_init: float = 1.6e-4
    means_lr_final: float = 1.6e-6
    scales_lr: float = 5e-3
    quats_lr: float = 1e-3
    opacities_lr: float = 5e-2
    sh0_lr: float = 2.5e-3
    shN_lr: float = 2.5e-3 / 20
    eps: float = 1e-15
    sh_degree: int = 3
    sh_degree_every: int = 50


@dataclass
class DensifyConfig:
    """Adaptive density control: the rules of 3DGS (gsplat ``DefaultStrategy``), thresholds scaled to the scene.

    Attributes:
        grad_threshold: grow Gaussians whose mean screen-space gradient (in NDC units) exceeds this (3DGS: 2e-4).
        clone_scale: grown Gaussians whose largest scale is <= this x scene extent are cloned, larger ones split
            (3DGS: 0.01).
        prune_opacity: prune Gaussians whose opacity falls below this (3DGS: 0.005).
        prune_scale: after the first opacity reset, prune Gaussians larger than this x scene extent (3DGS: 0.1).
        split_factor: a split Gaussian's two children have scales divided by this (3DGS: 1.6).
        start: first step at which density control runs (3DGS: 500 of 30k).
        stop: no density control from this step on (3DGS: 15k of 30k, half the run; here the first round's pseudo
            views can still grow Gaussians into the regions they reveal).
        every: run density control every this many steps (3DGS: 100; kept close to it rather than scaled 1/20, so
            the gradient statistics average over enough views).
        reset_every: reset opacities every this many steps while ``step < stop`` (3DGS: 3000); 0 disables.
        max_gaussians: growth stops at this many Gaussians (the highest gradients win); a CPU-budget bound, not in
            3DGS (on the demo scene at 128 x 96 growth reaches 30k by step 550 and a step then takes ~2 s on a
            core; raise it on a GPU: ``--preset paper``).
        prune_scale_by_distance: the size rule of pruning allows ``prune_scale x max(E, d)``, d = the Gaussian's
            distance to the nearest training camera (ours; 3DGS: ``prune_scale x E``, E from the camera spread).
            With a few views on a short baseline E is far smaller than the scene's depth, and 3DGS's rule deletes
            every far Gaussian after the first opacity reset (forward-facing scene, 3 views: 9988 -> 6123
            Gaussians, training PSNR 31.6 -> 6.8 dB for 450 steps); within E of a camera nothing changes.
    """

    grad_threshold: float = 2e-4
    clone_scale: float = 0.01
    prune_opacity: float = 0.005
    prune_scale: float = 0.1
    split_factor: float = 1.6
    start: int = 100
    stop: int = 1000
    every: int = 50
    reset_every: int = 500
    max_gaussians: int = 10_000
    prune_scale_by_distance: bool = True


@dataclass
class LoopConfig:
    """The co-refinement loop (paper section 3.3; clip settings of appendix A.3).

    Attributes:
        iterations_initial: steps on the K real views before the first round (the paper trains 7k steps first).
        rounds: restoration rounds.
        iterations_per_round: steps after each round's restoration.
        trajectory: the clip path (appendix A.3): ``"gsfixer"`` (default: reference view -> ellipse arc ->
            reference view, so both ends are real views), ``"ellipse"`` (the data-adaptive ellipse, cut into
            clips) or ``"pca_circle"`` (the PCA-plane circle, cut into clips).
        clips_per_round: clips rendered and restored per round (the paper renders two); ``"gsfixer"`` makes at most
            one clip per pair of neighbouring training views.
        clip_frames: frames per clip (paper: 49 at 480x720; CPU: 13).
        lambda_pseudo_start: weight of the pseudo-view loss at the first co-refinement step.
        lambda_pseudo_end: its weight at the last step; ``lambda_pseudo(t)`` follows a cosine from start to end over
            all co-refinement steps (the paper anneals it without giving the schedule: early rounds need the
            pseudo-views for coverage, later the real views should dominate so restoration artefacts are not baked
            in).
        lambda_ssim: the SSIM weight of L_photo = (1 - l) L1 + l (1 - SSIM) (paper, 3DGS: 0.2).
        v2g_target_depth: where V2G's target depth (it only masks occlusions) comes from: ``"cached"`` (default:
            the latest render of that frame, from the round's clip render, refreshed whenever the frame is drawn as
            a pseudo view; no extra render: step-time ratio 1.06 instead of 1.36 on the demo scene, same depth
            error) or ``"render"`` (a no-gradient render of the target frame at this very step, the paper's D_j).
        use_v2g: add the V2G term (``--no-v2g`` sets False: the same pipeline, seeds, trajectories and pseudo-view
            draws without it).
        checkpoint_every: also write a checkpoint every this many steps (0: only at phase and round ends).
        log_every: write a line to the run's ``log.jsonl`` every this many steps.
        background: the background colour of renders (3 floats in [0, 1]); with ``sky`` the sky replaces it.
        sky: composite a learnable sky at infinity behind the Gaussians (:mod:`.gs.sky`; opt-in, for captures with
            open sky: without it the sky is painted by Gaussians at a finite depth, docs/pipeline.md).
        sky_size: the sky map's rows (elevation, zenith to horizon) and columns (azimuth), equirectangular over
            the upper hemisphere; coarse on purpose, so a test view's unseen sky is interpolated from what the
            training views saw. Below the horizon the sky is ``background``; the texels the training views see
            start at grey 0.5, the others at ``background`` (what no training ray reaches shows what an empty
            pixel shows without the sky).
        sky_lr: Adam learning rate of the sky map's colours.
    """

    iterations_initial: int = 600
    rounds: int = 2
    iterations_per_round: int = 450
    trajectory: str = "gsfixer"
    clips_per_round: int = 2
    clip_frames: int = 13
    lambda_pseudo_start: float = 0.5
    lambda_pseudo_end: float = 0.1
    lambda_ssim: float = 0.2
    use_v2g: bool = True
    v2g_target_depth: str = "cached"
    checkpoint_every: int = 200
    log_every: int = 10
    background: tuple[float, float, float] = (0.0, 0.0, 0.0)
    sky: bool = False
    sky_size: tuple[int, int] = (8, 64)
    sky_lr: float = 0.01


@dataclass
class PipelineConfig:
    """Everything a run needs besides the data: see the nested configs.

    Attributes:
        seed: seeds every random draw of the pipeline (initialisation, view sampling, splits of Gaussians); CPU runs
            with the same seed and config are bitwise reproducible.
        init: :class:`InitConfig`.
        optim: :class:`OptimConfig`.
        densify: :class:`DensifyConfig`.
        loop: :class:`LoopConfig`.
    """

    seed: int = 0
    init: InitConfig = field(default_factory=InitConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    densify: DensifyConfig = field(default_factory=DensifyConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)

    def __post_init__(self) -> None:
        self.validate()

    @classmethod
    def cpu(cls) -> PipelineConfig:
        """The CPU budget: the dataclass defaults (the paper's settings scaled to a CPU, see the module docstring)."""
        return cls()

    @classmethod
    def paper(cls) -> PipelineConfig:
        """The paper's GPU settings: the GPU original of every CPU-scaled default (``docs/pipeline.md``).

        3DGS's schedule (30k steps: the paper's 7k initial steps, then two rounds of 11.5k; the split of the rounds
        is ours, the paper does not give it), SH degree +1 every 1000 steps, density control from step 500 to 15k
        every 100 with an opacity reset every 3000, 49-frame clips, no Gaussian or initial-point cap (a memory guard
        of :data:`PAPER_MAX_GAUSSIANS`), 100k random points (gsplat), a checkpoint every 1000 steps (ours: millions of
        Gaussians make the CPU's every 200 costly). Learning rates, thresholds and loss weights are the same in both
        presets; the image size (full resolution, ``--downscale 1``) is a command option (:data:`PRESETS`).
        """
        cfg = cls()
        cfg.init.max_points = PAPER_MAX_GAUSSIANS
        cfg.init.random_points = 100_000
        cfg.optim.sh_degree_every = 1000
        d = cfg.densify
        d.start, d.stop, d.every, d.reset_every = 500, 15_000, 100, 3000
        d.max_gaussians = PAPER_MAX_GAUSSIANS
        loop = cfg.loop
        loop.iterations_initial, loop.rounds, loop.iterations_per_round = 7000, 2, 11_500
        loop.clip_frames = 49
        loop.checkpoint_every = 1000
        cfg.validate()
        return cfg

    @property
    def total_iterations(self) -> int:
        """All training steps: the initial phase plus every round."""
        return self.loop.iterations_initial + self.loop.rounds * self.loop.iterations_per_round

    def set_total_iterations(self, n: int) -> None:
        """Rescale the initial phase and the rounds so that they add up to ``n`` steps, keeping their proportions.

        Density control and the SH schedule scale by the same factor, so ``--iterations`` stretches the schedule
        instead of cutting it off, with two floors: growth stays at least :data:`MIN_REFINE_EVERY` steps apart, and
        opacity resets that would come more often than every :data:`MIN_RESET_EVERY` steps are dropped.

        Raises:
            ConfigError: ``n`` is too small to give every phase at least one step.
        """
        phases = 1 + self.loop.rounds
        if n < phases:
            raise ConfigError(
                f"PipelineConfig.set_total_iterations: expected at least {phases} iterations (one per phase: the "
                f"initial training and {self.loop.rounds} rounds), got {n}.",
                expected=f">= {phases}",
                actual=n,
            )
        factor = n / self.total_iterations
        per_round = max(1, round(self.loop.iterations_per_round * factor))
        self.loop.iterations_per_round = per_round
        self.loop.iterations_initial = max(1, n - self.loop.rounds * per_round)
        d = self.densify
        d.start = round(d.start * factor)
        d.stop = round(d.stop * factor)
        # growth every few steps makes the count explode before the statistics mean anything, and an opacity reset
        # takes ~100-200 steps to recover (opacity lr 0.05 in logit space): short schedules keep >= 10 steps
        # between growths and drop resets that would come more often than every 200 steps
        d.every = max(min(d.every, MIN_REFINE_EVERY), round(d.every * factor))
        reset = round(d.reset_every * factor)
        d.reset_every = reset if reset >= MIN_RESET_EVERY else 0
        self.optim.sh_degree_every = max(1, round(self.optim.sh_degree_every * factor))
        self.validate()

    def validate(self) -> None:
        """Raise :class:`~v2g.errors.ConfigError` naming the first value out of its range."""
        bad = self.invalid_field()
        if bad is not None:
            name, value, expected = bad
            raise ConfigError(
                f"PipelineConfig: expected {name} {expected}, got {value!r}.", expected=expected, actual=value
            )

    def invalid_field(self) -> tuple[str, Any, str] | None:
        """The first value out of its range as ``(dotted name, value, expected)``, or None when all are valid.

        The command line uses it to name the option (``densify.max_gaussians`` is ``--densify.max-gaussians``).
        """
        checks: list[tuple[str, Any, bool, str]] = [
            (
                "init.method",
                self.init.method,
                self.init.method in ("sfm-train", "sfm-all", "random"),
                "'sfm-train', 'sfm-all' or 'random'",
            ),
            ("init.min_views", self.init.min_views, self.init.min_views >= 1, ">= 1"),
            ("init.max_points", self.init.max_points, self.init.max_points >= 1, ">= 1"),
            ("init.random_points", self.init.random_points, self.init.random_points >= 1, ">= 1"),
            ("init.opacity", self.init.opacity, 0.0 < self.init.opacity < 1.0, "in (0, 1)"),
            ("init.knn", self.init.knn, self.init.knn >= 1, ">= 1"),
            (
                "init.scale_max",
                self.init.scale_max,
                0.0 < self.init.scale_min <= self.init.scale_max,
                "> init.scale_min > 0",
            ),
            ("optim.sh_degree", self.optim.sh_degree, self.optim.sh_degree in (0, 1, 2, 3), "0, 1, 2 or 3"),
            (
                "optim.means_lr_final",
                self.optim.means_lr_final,
                0.0 < self.optim.means_lr_final <= self.optim.means_lr_init,
                "in (0, optim.means_lr_init]",
            ),
            ("optim.sh_degree_every", self.optim.sh_degree_every, self.optim.sh_degree_every >= 1, ">= 1"),
            ("densify.every", self.densify.every, self.densify.every >= 1, ">= 1"),
            ("densify.reset_every", self.densify.reset_every, self.densify.reset_every >= 0, ">= 0"),
            ("densify.split_factor", self.densify.split_factor, self.densify.split_factor > 1.0, "> 1"),
            ("densify.max_gaussians", self.densify.max_gaussians, self.densify.max_gaussians >= 1, ">= 1"),
            (
                "loop.iterations_initial",
                self.loop.iterations_initial,
                self.loop.iterations_initial >= 1,
                ">= 1",
            ),
            ("loop.rounds", self.loop.rounds, self.loop.rounds >= 0, ">= 0"),
            (
                "loop.iterations_per_round",
                self.loop.iterations_per_round,
                self.loop.iterations_per_round >= 1,
                ">= 1",
            ),
            (
                "loop.trajectory",
                self.loop.trajectory,
                self.loop.trajectory in ("gsfixer", "ellipse", "pca_circle"),
                "'gsfixer', 'ellipse' or 'pca_circle'",
            ),
            (
                "loop.v2g_target_depth",
                self.loop.v2g_target_depth,
                self.loop.v2g_target_depth in ("render", "cached"),
                "'render' or 'cached'",
            ),
            ("loop.log_every", self.loop.log_every, self.loop.log_every >= 1, ">= 1"),
            ("loop.clips_per_round", self.loop.clips_per_round, self.loop.clips_per_round >= 1, ">= 1"),
            (
                "loop.clip_frames",
                self.loop.clip_frames,
                self.loop.clip_frames >= 3,
                ">= 3 (V2G pairs use stride 2)",
            ),
            ("loop.lambda_ssim", self.loop.lambda_ssim, 0.0 <= self.loop.lambda_ssim <= 1.0, "in [0, 1]"),
            (
                "loop.lambda_pseudo_start",
                self.loop.lambda_pseudo_start,
                self.loop.lambda_pseudo_start >= 0.0,
                ">= 0",
            ),
            (
                "loop.lambda_pseudo_end",
                self.loop.lambda_pseudo_end,
                self.loop.lambda_pseudo_end >= 0.0,
                ">= 0",
            ),
            ("loop.checkpoint_every", self.loop.checkpoint_every, self.loop.checkpoint_every >= 0, ">= 0"),
            (
                "loop.background",
                self.loop.background,
                len(self.loop.background) == 3 and all(0.0 <= float(c) <= 1.0 for c in self.loop.background),
                "three floats in [0, 1]",
            ),
            (
                "loop.sky_size",
                self.loop.sky_size,
                len(self.loop.sky_size) == 2 and all(int(n) >= 2 for n in self.loop.sky_size),
                "two integers >= 2 (rows, columns)",
            ),
            (
                "loop.sky_lr",
                self.loop.sky_lr,
                math.isfinite(self.loop.sky_lr) and self.loop.sky_lr > 0.0,
                "> 0",
            ),
        ]
        for name, value, ok, expected in checks:
            if not ok:
                return name, value, expected
        return None

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable nested dict (tuples become lists)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, validate: bool = True) -> PipelineConfig:
        """Rebuild a config from :meth:`to_dict` output (missing keys keep their defaults).

        Args:
            data: the nested dict.
            validate: check the ranges (:meth:`validate`); False leaves that to the caller, which then names the
                value's source (the command line checks once all its layers are applied).

        Raises:
            ConfigError: an unknown key (for example a config written by another version), naming it; with
                ``validate``, a value out of its range.
        """
        sections = {"init": InitConfig, "optim": OptimConfig, "densify": DensifyConfig, "loop": LoopConfig}
        kwargs: dict[str, Any] = {}
        for key, value in data.items():
            if key in sections:
                sub = sections[key]
                if not isinstance(value, dict):
                    raise ConfigError(
                        f"PipelineConfig.from_dict: expected section {key!r} to be a mapping of its fields, got "
                        f"{value!r}.",
                        expected="a mapping",
                        actual=value,
                    )
                known = {f.name for f in dataclasses.fields(sub)}
                unknown = sorted(set(value) - known)
                if unknown:
                    raise ConfigError(
                        f"PipelineConfig.from_dict: unknown key(s) {unknown} in section {key!r}; known: "
                        f"{sorted(known)}.",
                        expected=sorted(known),
                        actual=unknown,
                    )
                value = {k: tuple(v) if k in ("background", "sky_size") else v for k, v in value.items()}
                kwargs[key] = sub(**value)
            elif key == "seed":
                kwargs[key] = int(value)
            else:
                raise ConfigError(
                    f"PipelineConfig.from_dict: unknown key {key!r}; known: ['seed', {', '.join(map(repr, sections))}].",
                    expected=["seed", *sections],
                    actual=key,
                )
        if validate:
            return cls(**kwargs)
        cfg = cls()  # valid defaults; plain attribute assignment below skips __post_init__'s check
        for key, value in kwargs.items():
            setattr(cfg, key, value)
        return cfg


@dataclass(frozen=True)
class Preset:
    """A named starting point of the command line (``--preset NAME``): a pipeline config and the image size.

    Attributes:
        name: ``"cpu"`` or ``"paper"``.
        make: builds a fresh :class:`PipelineConfig` (the presets are mutable dataclasses: never shared).
        downscale: the ``--downscale`` factor that goes with it (CPU: 2, the paper: full resolution).
        summary: one line for ``--help``.
    """

    name: str
    make: Callable[[], PipelineConfig]
    downscale: float
    summary: str


PRESETS: dict[str, Preset] = {
    "cpu": Preset(
        "cpu",
        PipelineConfig.cpu,
        2.0,
        "the CPU budget (the defaults): 1500 steps, 10k Gaussians, 13-frame clips",
    ),
    "paper": Preset(
        "paper",
        PipelineConfig.paper,
        1.0,
        "the paper's GPU settings: 30k steps (7k initial), no Gaussian cap, 49-frame clips, full resolution",
    ),
}
"""``--preset`` choices; the precedence on the command line is preset < ``--config`` file < explicit options."""


def lambda_pseudo(step: int, cfg: LoopConfig) -> float:
    """The pseudo-view weight at co-refinement step ``step`` (0 = the first step after the first restoration).

    A cosine from ``cfg.lambda_pseudo_start`` to ``cfg.lambda_pseudo_end`` over the ``rounds * iterations_per_round``
    co-refinement steps; constant at the end value afterwards.
    """
    total = max(1, cfg.rounds * cfg.iterations_per_round - 1)
    t = min(max(step, 0), total) / total
    return cfg.lambda_pseudo_end + 0.5 * (cfg.lambda_pseudo_start - cfg.lambda_pseudo_end) * (
        1.0 + math.cos(math.pi * t)
    )
