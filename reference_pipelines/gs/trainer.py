"""One sparse-view 3DGS optimisation step, the way 3DGS takes it, with room for extra loss terms.

:class:`SceneTrainer` owns the Gaussians, their Adam, the density-control statistics and the step counter. A step
renders a batch of C views in one renderer call (the co-refinement loop batches one real and one pseudo view),
forms ``sum_c w_c L_photo(render_c, target_c)`` (each view's L_photo a mean over its pixels), lets a caller add terms
that need the same render (the V2G term reuses the pseudo view's depth), backpropagates, accumulates the
screen-space statistics, takes the Adam step and then runs density control (after the step, so no update is lost to
a replaced parameter without gradient). The position lr follows its exponential decay; the active SH degree grows by
one every ``optim.sh_degree_every`` steps (3DGS).

With ``loop.sky`` the trainer also owns a :class:`~.sky.SkyMap` (and its Adam): every render is composited over it
(the background colour below the horizon), and a step updates it with the Gaussians.

Everything random goes through the trainer's own seeded CPU generator, so a CPU run is bitwise reproducible.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor

from v2g.errors import ConfigError, ShapeError

from ..config import PipelineConfig
from ..render.protocol import Renderer, RenderOutput
from .densify import DensifyState, accumulate, density_control, remove
from .gaussians import GaussianModel
from .optim import make_optimizer, means_lr, set_means_lr
from .photometric import photometric_loss, psnr
from .sky import SkyMap

__all__ = ["ExtraLoss", "SceneTrainer", "StepResult"]

ExtraLoss = Callable[[RenderOutput, Tensor], tuple[Tensor, dict[str, Any]]]
"""``fn(render, base_loss) -> (term, info)``: a loss term computed from this step's render (added to the base loss
before backward) and a record for the logs."""


@dataclass
class StepResult:
    """What one step did.

    Attributes:
        step: the index of the step just taken (0-based).
        loss: the total loss (float).
        base_loss: ``sum_c w_c L_photo`` (float).
        view_losses: each view's L_photo (floats).
        psnr: PSNR of the first view of the batch (dB).
        densify: the counts returned by :func:`~.densify.density_control`, plus ``nonfinite_grad`` (Gaussians
            whose non-finite gradient was zeroed for this step) and ``nonfinite_removed`` (Gaussians removed
            because a parameter was non-finite); both are logged when non-zero.
        extra: the extra term's info record (empty without one).
        num_gaussians: N after density control.
    """

    step: int
    loss: float
    base_loss: float
    view_losses: list[float]
    psnr: float
    densify: dict[str, int]
    extra: dict[str, Any] = field(default_factory=dict)
    num_gaussians: int = 0


class SceneTrainer:
    """Optimises a :class:`~.gaussians.GaussianModel` with the 3DGS recipe.

    Args:
        model: the Gaussians (moved to ``device``).
        cfg: the pipeline configuration (optimiser, density control, SSIM weight, background, seed).
        renderer: a :class:`~.render.protocol.Renderer`.
        scene_extent: the scene radius (position lr and density thresholds scale with it).
        device: where the model and the renders live.
        camera_centres: (C, 3) the training cameras' centres (the distance-aware pruning rule,
            ``densify.prune_scale_by_distance``; None: 3DGS's rule).
        sky_up: (3,) the world's up direction, the frame of the sky map; needed with ``loop.sky`` (the training
            cameras' mean up, :func:`~..loop.trajectories.camera_up`).

    Raises:
        ConfigError: ``loop.sky`` is on and ``sky_up`` is None.
    """

    def __init__(
        self,
        model: GaussianModel,
        cfg: PipelineConfig,
        renderer: Renderer,
        scene_extent: float,
        device: torch.device | str = "cpu",
        camera_centres: Tensor | None = None,
        sky_up: Tensor | None = None,
    ) -> None:
        self.device = torch.device(device)
        self.camera_centres = (
            None if camera_centres is None else camera_centres.detach().float().to(self.device)
        )
        self.model = model.to(self.device)
        self.cfg = cfg
        self.renderer = renderer
        self.scene_extent = float(scene_extent)
        self.optimizer = make_optimizer(self.model, cfg.optim, self.scene_extent)
        self.densify_state = DensifyState.zeros(len(self.model), self.device)
        self.generator = torch.Generator().manual_seed(cfg.seed * 1000 + 3)
        self.step = 0
        self.background = torch.tensor(cfg.loop.background, dtype=torch.float32, device=self.device)
        self.sky: SkyMap | None = None
        self.sky_optimizer: torch.optim.Adam | None = None
        if cfg.loop.sky:
            if sky_up is None:
                raise ConfigError(
                    "SceneTrainer: loop.sky needs sky_up, the world's up direction (e.g. camera_up(train_w2c)).",
                    expected="a (3,) tensor",
                    actual=None,
                )
            rows, cols = cfg.loop.sky_size
            self.sky = SkyMap(sky_up, int(rows), int(cols), below=self.background).to(self.device)
            self.sky_optimizer = torch.optim.Adam(
                self.sky.parameters(), lr=cfg.loop.sky_lr, eps=cfg.optim.eps
            )

    @property
    def sh_degree(self) -> int:
        """The SH degree in use at the current step."""
        return min(self.model.sh_degree, self.step // self.cfg.optim.sh_degree_every)

    def render(
        self, K: Tensor, w2c: Tensor, width: int, height: int, *, sh_degree: int | None = None
    ) -> RenderOutput:
        """Render the model into C cameras (gradients flow when autograd is on).

        Args:
            K: (C, 3, 3) intrinsics in pixels at ``height`` x ``width`` (pixel centres at j + 0.5).
            w2c: (C, 4, 4) world-to-camera, OpenCV axes.
            width: W in pixels.
            height: H in pixels.
            sh_degree: the SH degree to evaluate (default: the current one).
        """
        m = self.model
        c = int(K.shape[0])
        out = self.renderer(
            m.means,
            m.quats,
            m.scales,
            m.opacities,
            m.colors,
            w2c.to(self.device, torch.float32),
            K.to(self.device, torch.float32),
            int(width),
            int(height),
            sh_degree=self.sh_degree if sh_degree is None else sh_degree,
            backgrounds=None if self.sky is not None else self.background.expand(c, 3),
        )
        if self.sky is None:
            return out
        sky = self.sky(K.to(self.device, torch.float32), w2c.to(self.device, torch.float32), width, height)
        return dataclasses.replace(out, rgb=out.rgb + (1.0 - out.alpha) * sky)

    @torch.no_grad()
    def render_chunked(self, K: Tensor, w2c: Tensor, width: int, height: int, chunk: int = 4) -> RenderOutput:
        """Render many cameras without gradients, ``chunk`` at a time (bounds memory); means2d/radii are empty."""
        outs = [
            self.render(K[i : i + chunk], w2c[i : i + chunk], width, height) for i in range(0, len(K), chunk)
        ]
        cat = lambda name: torch.cat([getattr(o, name) for o in outs])
        return RenderOutput(
            cat("rgb"), cat("depth"), cat("alpha"), torch.empty(0), torch.empty(0), width, height
        )

    def train_step(
        self,
        K: Tensor,
        w2c: Tensor,
        targets: Tensor,
        weights: list[float],
        extra: ExtraLoss | None = None,
    ) -> StepResult:
        """One optimisation step on C views rendered together.

        Args:
            K: (C, 3, 3) intrinsics at the targets' resolution.
            w2c: (C, 4, 4) world-to-camera.
            targets: (C, 3, H, W) target images in [0, 1].
            weights: C weights of the views' photometric losses (1 for a real view, ``lambda_pseudo(t)`` for a
                pseudo view).
            extra: an optional :data:`ExtraLoss` (the V2G term).

        Raises:
            ShapeError: the batch sizes of K, w2c, targets and weights differ.
        """
        c, _, height, width = targets.shape
        if not (K.shape[0] == w2c.shape[0] == c == len(weights)):
            raise ShapeError(
                f"SceneTrainer.train_step: expected K, w2c, targets and weights for the same C views, got "
                f"{K.shape[0]}, {w2c.shape[0]}, {c} and {len(weights)}.",
                actual=(K.shape[0], w2c.shape[0], c, len(weights)),
            )
        cfg = self.cfg
        set_means_lr(self.optimizer, means_lr(self.step, cfg.optim, self.scene_extent, cfg.total_iterations))
        targets = targets.to(self.device)
        out = self.render(K, w2c, width, height)
        if out.means2d.requires_grad:
            out.means2d.retain_grad()
        view_losses = [
            photometric_loss(out.rgb[i : i + 1], targets[i : i + 1], cfg.loop.lambda_ssim) for i in range(c)
        ]
        base = sum(w * l for w, l in zip(weights, view_losses))
        loss = base
        info: dict[str, Any] = {}
        if extra is not None:
            term, info = extra(out, base)
            loss = loss + term
        loss.backward()
        bad_grad = self._zero_nonfinite_gradients()
        # a non-finite texel gradient must not reach the sky's Adam moments
        if self.sky is not None and self.sky.texture.grad is not None:
            self.sky.texture.grad.nan_to_num_(nan=0.0, posinf=0.0, neginf=0.0)
        if out.means2d.grad is not None:
            g = out.means2d.grad
            accumulate(self.densify_state, torch.where(torch.isfinite(g), g, 0.0), out.radii, width, height)
        self.optimizer.step()
        self.optimizer.zero_grad(set_to_none=True)
        if self.sky_optimizer is not None:
            self.sky_optimizer.step()
            self.sky_optimizer.zero_grad(set_to_none=True)
        bad_params = self._remove_nonfinite_gaussians()
        counts = density_control(
            self.model,
            self.optimizer,
            self.densify_state,
            self.step,
            cfg.densify,
            self.scene_extent,
            self.generator,
            camera_centres=self.camera_centres,
        )
        counts["nonfinite_grad"], counts["nonfinite_removed"] = bad_grad, bad_params
        result = StepResult(
            step=self.step,
            loss=float(loss.detach()),
            base_loss=float(base.detach()),
            view_losses=[float(v.detach()) for v in view_losses],
            psnr=float(psnr(out.rgb[:1].detach(), targets[:1])),
            densify=counts,
            extra=info,
            num_gaussians=len(self.model),
        )
        self.step += 1
        return result

    @torch.no_grad()
    def _zero_nonfinite_gradients(self) -> int:
        """Zero every gradient of the Gaussians whose gradient has a non-finite entry; returns how many.

        One degenerate Gaussian (or a non-finite extra term reaching it) must not write NaN into its parameters
        and Adam moments; the rest of the step stays valid.
        """
        params = [p for p in self.model.params.values() if p.grad is not None]
        if not params:
            return 0
        bad = torch.zeros(len(self.model), dtype=torch.bool, device=params[0].device)
        for p in params:
            bad |= ~torch.isfinite(p.grad).reshape(p.shape[0], -1).all(dim=1)
        n = int(bad.sum())
        if n:
            for p in params:
                p.grad[bad] = 0.0
        return n

    def _remove_nonfinite_gaussians(self) -> int:
        """Remove the Gaussians with a non-finite parameter (with their Adam moments); returns how many."""
        with torch.no_grad():
            bad = torch.zeros(len(self.model), dtype=torch.bool, device=self.device)
            for p in self.model.params.values():
                bad |= ~torch.isfinite(p).reshape(p.shape[0], -1).all(dim=1)
            n = int(bad.sum())
        if n:
            remove(self.model, self.optimizer, self.densify_state, bad)
        return n

    # -- checkpoints ------------------------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Everything that determines the next steps: parameters, Adam, statistics, generator, step."""
        names = [g["name"] for g in self.optimizer.param_groups]
        return {
            "params": {k: v.detach().cpu() for k, v in self.model.params.items()},
            "sh_degree": self.model.sh_degree,
            "optimizer": self.optimizer.state_dict(),
            "group_names": names,
            "densify": {k: v.cpu() for k, v in self.densify_state.state_dict().items()},
            "generator": self.generator.get_state(),
            "step": self.step,
            "scene_extent": self.scene_extent,
            **({} if self.sky is None else {"sky": self.sky_state_dict()}),
        }

    def sky_state_dict(self) -> dict[str, Any]:
        """The sky map (frame and texture) and its Adam, on the CPU (:meth:`load_sky`)."""
        if self.sky is None or self.sky_optimizer is None:
            raise ConfigError("SceneTrainer.sky_state_dict: this trainer has no sky (loop.sky is off).")
        return {
            "map": {k: v.detach().cpu() for k, v in self.sky.state_dict().items()},
            "optimizer": self.sky_optimizer.state_dict(),
        }

    def load_sky(self, sd: dict[str, Any]) -> None:
        """Restore :meth:`sky_state_dict` (its frame included: a run resumes with the sky it was trained with).

        Raises:
            ConfigError: this trainer has no sky, or the map's size differs from ``loop.sky_size``.
        """
        if self.sky is None or self.sky_optimizer is None:
            raise ConfigError(
                "SceneTrainer.load_sky: the checkpoint has a sky but loop.sky is off; resume with the run's own "
                "config (loop.sky true)."
            )
        texture = sd["map"]["texture"]
        if tuple(texture.shape) != tuple(self.sky.texture.shape):
            raise ConfigError(
                f"SceneTrainer.load_sky: the checkpoint's sky map is {tuple(texture.shape[1:])}, loop.sky_size is "
                f"{tuple(self.sky.texture.shape[1:])}; resume with the run's own config.",
                expected=tuple(self.sky.texture.shape[1:]),
                actual=tuple(texture.shape[1:]),
            )
        self.sky.load_state_dict({k: v.to(self.device) for k, v in sd["map"].items()})
        self.sky_optimizer.load_state_dict(sd["optimizer"])

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` (the parameter count may differ from the current model's)."""
        self.model = GaussianModel(sd["params"], sh_degree=sd["sh_degree"]).to(self.device)
        self.scene_extent = float(sd["scene_extent"])
        self.optimizer = make_optimizer(self.model, self.cfg.optim, self.scene_extent)
        self.optimizer.load_state_dict(sd["optimizer"])
        self.densify_state = DensifyState.from_state_dict(
            {k: v.to(self.device) for k, v in sd["densify"].items()}
        )
        self.generator.set_state(sd["generator"])
        self.step = int(sd["step"])
        if "sky" in sd:
            self.load_sky(sd["sky"])
        elif self.sky is not None:
            raise ConfigError(
                "SceneTrainer.load_state_dict: loop.sky is on but the checkpoint has no sky; resume with the run's "
                "own config (loop.sky false)."
            )
