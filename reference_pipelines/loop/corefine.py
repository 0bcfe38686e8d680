"""The Bi-FlowGS co-refinement loop (paper section 3.3): train, restore, replace the pseudo-views, train with V2G.

Schedule (``cfg.loop``; ``I0 = iterations_initial``, ``IR = iterations_per_round``):

1. Steps ``0 .. I0 - 1``: 3DGS on the K real views only (one real view per step, each view once per epoch in a
   seeded random order, as in 3DGS).
2. For each round ``r = 0 .. rounds - 1``, at step ``I0 + r IR``: render ``clips_per_round`` clips along the
   trajectory (appendix A.3) from the current Gaussians, with depth and alpha; restore them with the restorer (then
   ``degrade``, when asked); **replace** the pseudo-view store (:class:`~.pseudo_views.PseudoViews`: frames,
   cameras and cached target depths by ``(clip_id, t)``) with the restored clips; ``reg.clear()`` and
   ``reg.add_clip(...)`` for each clip; then ``IR`` steps of
   ``L = L_real + lambda_pseudo(t) L_pseudo + lambda_V2G L_V2G`` with one real and one pseudo view per step
   (rendered together in one call) and one V2G pair.

Where V2G's information comes from: the restorer. With ``none`` the pseudo-views are the current renders and the
teacher flow agrees with the current geometry (V2G then mostly adds nothing); a video model or, on benchmark scenes,
the ``oracle`` (+ ``degrade``) brings knowledge from outside the model.

Cost: V2G's source depth is the pseudo view's render, which the step makes anyway:
``reg.sample_pair(source=(clip_id, t))`` draws the pair among those starting at this step's pseudo frame (with the
regularizer's own generator). The target depth only masks occlusions: by default (``loop.v2g_target_depth = "cached"``) it is the
latest render of that frame (the round's clip render, refreshed whenever the frame is drawn as a pseudo view; each
frame is redrawn every few dozen steps), so V2G needs no extra render at all, at the price of a slightly stale
occlusion mask; ``"render"`` renders it afresh without gradients. The pair
distribution is uniform over source frames, then over that frame's pairs, instead of uniform over all pairs: end
frames of a clip have fewer partners and are drawn a little more often per pair.

``--no-v2g`` runs the identical pipeline without the V2G term: the same seeds, trajectories and real/pseudo-view
draws (the pipeline's generators never feed V2G, whose sampler has its own).

Checkpoints hold everything that determines the next steps (the Gaussians, Adam, density statistics, all
generators, the pseudo-view store with its cached depths, the regularizer's state and teacher cache), so
``--resume`` continues bitwise identically on the CPU; checkpoints of the layout before the store (a flat buffer
and a separate depth cache) still resume (:func:`~.pseudo_views.legacy_state_dict`). One is written after the initial phase, after each round's restoration (a finished
restoration is never redone), every ``checkpoint_every`` steps and at the end.
"""

from __future__ import annotations

import json
import math
import os
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

import v2g
from v2g.errors import ConfigError
from v2g.reliability import TRUST_INFO_KEYS
from v2g.resolution import resize_frames

from ..config import PipelineConfig, lambda_pseudo
from ..data.scene import SceneData
from ..gs.checkpoint import CHECKPOINT_NAME, atomic_write_text, load_checkpoint, save_checkpoint
from ..gs.gaussians import GaussianModel, initial_points
from ..gs.ply import write_ply
from ..gs.trainer import SceneTrainer, StepResult
from ..gs.viewer import write_graphdeco_layout
from ..render.protocol import Renderer, RenderOutput
from ..restorers.protocol import ClipToRestore, Restorer
from ..viz.video import write_video
from .pseudo_views import PseudoViews, legacy_state_dict
from .tensorboard import ScalarLog
from .trajectories import Trajectory, camera_up, ellipse_trajectory, gsfixer_clips, pca_circle_trajectory

__all__ = ["CoRefinement", "dataset_frame_model"]


def dataset_frame_model(model: GaussianModel, scene: SceneData) -> GaussianModel:
    """A copy of ``model`` mapped from the pipeline's normalised frame back to the dataset's own frame (the frame of
    its ``sparse/0``): centres through the inverse similarity, log scales minus ``log(scale)``; rotations and colours
    are unchanged (the similarity has no rotation)."""
    norm = scene.normalization
    params = {k: v.detach().clone() for k, v in model.params.items()}
    if norm is not None:
        params["means"] = norm.points_to_dataset(params["means"].double()).float()
        params["scales"] = params["scales"] - math.log(norm.scale)
    return GaussianModel(params, sh_degree=model.sh_degree)


class CoRefinement:
    """One run of the co-refinement loop on a (normalised) scene.

    Args:
        scene: the scene in the pipeline's frame (see :func:`~.data.scene.normalize_scene`; the trainer's thresholds
            assume the training cameras' spread is about 1).
        train: the training image indices.
        cfg: the pipeline configuration.
        renderer: a :class:`~.render.protocol.Renderer`.
        restorer: a :class:`~.restorers.protocol.Restorer`.
        out_dir: the run folder (created).
        device: where the Gaussians live.
        degrade: simulated-artefact level in [0, 1] applied after the restorer (0: none; see
            :func:`~.restorers.degrade.degrade`), seeded by ``cfg.seed`` and the clip id.
        families: the artefact families of ``degrade`` (names, ``"motion"`` = those that keep motion true, the
            default, or ``"all"``).
        v2g_config: the regularizer's settings (default: the paper's, seeded with ``cfg.seed``).
        teacher: the flow teacher (default :class:`v2g.DISTeacher`).
        scene_extent: the scene radius for the 3DGS thresholds (default: 1.1 x the largest distance of a training
            camera from their centroid, the 3DGS rule).
        progress: show a tqdm progress bar (restoration rounds show their clips on it).
        on_restored: called after each restoration round with ``(round_index, seconds)``: the wall time of
            rendering, restoring and installing its clips (the bench separates it from the training time).
        eval_views: held-out image indices scored at the evaluation points (end of the initial phase, of each round
            and of training) into tensorboard's ``test/*`` and ``log.jsonl`` (``"event": "eval"``); None: none.
        score_views: ``(trainer, scene, indices) -> {name: value}``, the scores of ``eval_views`` (the CLI
            passes :func:`..evaluate.views.evaluate_views`, which this layer may not import); required with
            ``eval_views``.
        tensorboard: write tensorboard scalars into ``out_dir`` (:mod:`.tensorboard`).
        viewer_layout: also write graphdeco's ``point_cloud/iteration_N/point_cloud.ply``, ``cameras.json`` and
            ``cfg_args`` at the end (:mod:`..gs.viewer`; SIBR and SuperSplat open the run folder directly).
    """

    def __init__(
        self,
        scene: SceneData,
        train: list[int],
        cfg: PipelineConfig,
        renderer: Renderer,
        restorer: Restorer,
        out_dir: str | os.PathLike,
        *,
        device: torch.device | str = "cpu",
        degrade: float = 0.0,
        families: str | Sequence[str] = "motion",
        v2g_config: v2g.V2GConfig | None = None,
        teacher: Any = None,
        scene_extent: float | None = None,
        progress: bool = True,
        on_restored: Callable[[int, float], None] | None = None,
        eval_views: Sequence[int] | None = None,
        score_views: Callable[[SceneTrainer, SceneData, list[int]], dict[str, float]] | None = None,
        tensorboard: bool = True,
        viewer_layout: bool = False,
    ) -> None:
        if not train:
            raise ConfigError("CoRefinement: the training split is empty; pass at least one training view.")
        if not 0.0 <= degrade:
            raise ConfigError(
                f"CoRefinement: expected degrade >= 0 (0 = none .. 1 = strong), got {degrade}.",
                expected=">= 0",
                actual=degrade,
            )
        self.scene, self.train, self.cfg = scene, list(train), cfg
        self.restorer, self.degrade, self.families = restorer, float(degrade), families
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.progress = progress
        self.eval_views = list(eval_views) if eval_views else []
        if self.eval_views and score_views is None:
            raise ConfigError(
                "CoRefinement: eval_views needs score_views, the function that scores them (e.g. "
                "v2g.reference_pipelines.evaluate.views.evaluate_views)."
            )
        self.score_views = score_views
        self.tb = ScalarLog(self.out_dir) if tensorboard else None
        self.viewer_layout = viewer_layout
        self._evaluated_steps: set[int] = set()
        #: ``(k, n)`` callback while a round restores clip k of n (``run`` shows it on the progress bar)
        self.restore_progress: Callable[[int, int], None] | None = None
        self.height, self.width = scene.height, scene.width
        seed = cfg.seed * 1000
        self.real_gen = torch.Generator().manual_seed(seed + 1)
        self.pseudo_gen = torch.Generator().manual_seed(seed + 2)
        self._perm: list[int] = []
        self.last_views: tuple[int, int | None] = (
            -1,
            None,
        )  # (real image index, pseudo-view index) of the last step
        centres = scene.camera_centers()[self.train].double()
        spread = float((centres - centres.mean(0)).norm(dim=1).max())
        self.scene_extent = (
            float(scene_extent) if scene_extent is not None else 1.1 * (spread if spread > 1e-9 else 1.0)
        )
        self.train_images = torch.stack([scene.image(i) for i in self.train])
        self.train_K, self.train_w2c = scene.K[self.train].float(), scene.w2c[self.train].float()
        model, self.init_method = self._initial_model(centres.mean(0).float())
        self.trainer = SceneTrainer(
            model,
            cfg,
            renderer,
            self.scene_extent,
            device,
            camera_centres=centres.float(),
            sky_up=camera_up(self.train_w2c) if cfg.loop.sky else None,
        )
        if self.trainer.sky is not None:  # grey where the training views look, the background elsewhere
            self.trainer.sky.start_where_seen(self.train_K, self.train_w2c, self.width, self.height)
        #: the round's pseudo views: frames, cameras and cached target depths (:mod:`.pseudo_views`)
        self.pseudo = PseudoViews()
        self.restored_round = -1
        self.reg: v2g.V2GRegularizer | None = None
        self.on_restored = on_restored
        if cfg.loop.use_v2g:
            vcfg = v2g_config if v2g_config is not None else v2g.V2GConfig(seed=cfg.seed)
            self.reg = v2g.V2GRegularizer(
                vcfg, teacher=teacher, plugin_manager=v2g.get_plugin_manager(autoload=False)
            )

    # -- set-up -----------------------------------------------------------------------------------------------------
    def _initial_model(self, center: Tensor) -> tuple[GaussianModel, str]:
        from ..data.splits import init_points_mask

        cfg = self.cfg
        gen = torch.Generator().manual_seed(cfg.seed * 1000)
        has_points = self.scene.points.shape[0] > 0
        seen = init_points_mask(self.scene, self.train, min_views=cfg.init.min_views) if has_points else None
        pts, rgb, used = initial_points(
            cfg.init,
            points=self.scene.points if has_points else None,
            rgb=self.scene.point_colors,
            seen_by_training_views=seen,
            center=center,
            scene_extent=self.scene_extent,
            generator=gen,
        )
        model = GaussianModel.from_points(
            pts, rgb, scene_extent=self.scene_extent, cfg=cfg.init, sh_degree=cfg.optim.sh_degree
        )
        return model, used

    # -- schedule ---------------------------------------------------------------------------------------------------
    def round_at(self, step: int) -> int:
        """The round whose pseudo-views step ``step`` trains with (-1: the initial phase)."""
        loop = self.cfg.loop
        if step < loop.iterations_initial:
            return -1
        return min((step - loop.iterations_initial) // loop.iterations_per_round, loop.rounds - 1)

    def trajectories(self, round_index: int) -> list[Trajectory]:
        """The clips of round ``round_index`` (``loop.trajectory``, ``loop.clip_frames`` frames each)."""
        loop = self.cfg.loop
        K, w2c = self.train_K.double(), self.train_w2c.double()
        n, t = loop.clips_per_round, loop.clip_frames
        if loop.trajectory == "gsfixer" and len(self.train) >= 2:
            clips = gsfixer_clips(K, w2c, t, round_index=round_index)
            if len(clips) > n:
                keep = np.round(np.linspace(0, len(clips) - 1, n)).astype(int)
                clips = [clips[int(k)] for k in keep]
            return clips
        make = pca_circle_trajectory if loop.trajectory == "pca_circle" else ellipse_trajectory
        path = make(K, w2c, n * t, round_index=round_index)
        return [
            Trajectory(path.K[k * t : (k + 1) * t], path.w2c[k * t : (k + 1) * t], {}, path.kind, round_index)
            for k in range(n)
        ]

    # -- one round of restoration -----------------------------------------------------------------------------------
    def restore_round(self, round_index: int) -> None:
        """Render, restore and install the clips of ``round_index`` (pseudo-views and V2G teacher clips);
        ``self.restore_progress(k, n)``, when set, is called before clip ``k`` of ``n`` (and with ``k = n`` at the
        end)."""
        progress = self.restore_progress
        h, w = self.height, self.width
        from ..restorers.registry import restore_clip  # restorers import their own optional pieces lazily

        pseudo = PseudoViews()
        cache_depth = self.reg is not None and self.cfg.loop.v2g_target_depth == "cached"
        labels: dict[str, Any] = {}
        if self.reg is not None:
            self.reg.clear()
        trajectories = self.trajectories(round_index)
        for k, traj in enumerate(trajectories):
            if progress is not None:
                progress(k, len(trajectories))
            clip_id = f"r{round_index}c{k}"
            K, w2c = traj.K.float(), traj.w2c.float()
            render = self.trainer.render_chunked(K, w2c, w, h)
            cams = v2g.Cameras(K, w2c, h, w)
            refs = {int(t): self.train_images[int(i)] for t, i in traj.references.items()}
            clip = ClipToRestore(
                frames=render.rgb.clamp(0, 1).cpu(),
                depths=render.depth.cpu(),
                alphas=render.alpha.cpu(),
                cameras=cams,
                references=refs,
                clip_id=clip_id,
                metadata={"round": round_index, "kind": traj.kind},
            )
            out = restore_clip(
                self.restorer, clip, degrade_level=self.degrade, families=self.families, seed=self.cfg.seed
            )
            # a restorer may work at a larger size (oracle-2x, video models): the teacher gets its frames as they
            # are (the core resamples the flow exactly), the pseudo-views the area average on the render grid
            restored_full = out.frames.float().clamp(0, 1)
            restored = resize_frames(restored_full, h, w)
            labels = out.metadata
            write_video(self.out_dir / "clips" / f"{clip_id}_rendered.mp4", clip.frames)
            write_video(self.out_dir / "clips" / f"{clip_id}_restored.mp4", restored_full)
            if self.reg is not None:
                self.reg.add_clip(restored_full, cams, clip_id=clip_id)
            pseudo.add_clip(clip_id, restored.cpu(), cams, depths=render.depth if cache_depth else None)
        if progress is not None:
            progress(len(trajectories), len(trajectories))
        self.pseudo = pseudo
        self.restored_round = round_index
        self._log(
            {
                "event": "restored",
                "round": round_index,
                "clips": len(pseudo.clip_ids),
                "frames": len(pseudo),
                **labels,
            }
        )
        # what V2G may draw from this round (directed pairs), and the axial pairs left out
        if self.reg is not None:
            stats = [self.reg.clip_stats(cid) for cid in pseudo.clip_ids if cid in self.reg.clip_ids]
            self._log(
                {
                    "event": "v2g_pairs",
                    "round": round_index,
                    "pairs": sum(int(st["pairs"]) for st in stats),
                    "axial_pairs": sum(int(st["axial_pairs"]) for st in stats),
                }
            )

    # -- one step ---------------------------------------------------------------------------------------------------
    def _next_real(self) -> int:
        if not self._perm:
            self._perm = torch.randperm(len(self.train), generator=self.real_gen).tolist()
        return self._perm.pop(0)

    def step_once(self) -> StepResult:
        """Draw the views of the current step and take it."""
        tr = self.trainer
        real = self._next_real()
        self.last_views = (self.train[real], None)
        K, w2c, targets, weights = (
            self.train_K[real : real + 1],
            self.train_w2c[real : real + 1],
            self.train_images[real : real + 1],
            [1.0],
        )
        extra = None
        if self.round_at(tr.step) >= 0 and len(self.pseudo):
            view = self.pseudo.sample(self.pseudo_gen)
            lam = lambda_pseudo(tr.step - self.cfg.loop.iterations_initial, self.cfg.loop)
            K = torch.cat([K, view.K])
            w2c = torch.cat([w2c, view.w2c])
            targets = torch.cat([targets, view.frame])
            weights = [1.0, lam]
            self.last_views = (self.train[real], view.index)
            if self.reg is not None:
                extra = self._v2g_term((view.clip_id, view.t))
        result = tr.train_step(K, w2c, targets, weights, extra)
        return result

    def _v2g_term(
        self, want: tuple[str, int]
    ) -> Callable[[RenderOutput, Tensor], tuple[Tensor, dict[str, Any]]]:
        reg, tr = self.reg, self.trainer
        if reg is None:
            raise ConfigError("CoRefinement._v2g_term: V2G is off in this run (loop.use_v2g=False).")
        pair = reg.sample_pair(source=want)
        h, w = self.height, self.width
        cached = self.cfg.loop.v2g_target_depth == "cached"

        def term(out: RenderOutput, base: Tensor) -> tuple[Tensor, dict[str, Any]]:
            if pair is None:
                return base.new_zeros(()), {"skipped": "no clips"}
            reused = (pair.clip_id, pair.src) == want
            if reused:
                depth_src, alpha_src = out.depth[1:2], out.alpha[1:2]
            else:
                src = tr.render(pair.cameras_src.K, pair.cameras_src.w2c, w, h)
                depth_src, alpha_src = src.depth, src.alpha
            if cached:
                self.pseudo.refresh_depth(*want, out.depth[1:2])
                depth_dst = self.pseudo.cached_depth(pair.clip_id, pair.dst)
            else:
                with torch.no_grad():
                    depth_dst = tr.render(pair.cameras_dst.K, pair.cameras_dst.w2c, w, h).depth
            res = reg.loss_from_depths(pair, depth_src, depth_dst, alpha_src=alpha_src, base_loss=base)
            return res.loss, {**res.info, "reused_render": reused, "pseudo_frame": list(want)}

        return term

    # -- the loop ---------------------------------------------------------------------------------------------------
    def run(self, *, stop_at: int | None = None) -> None:
        """Run (or continue) the loop to the end, or until step ``stop_at`` (tests use it to simulate a kill)."""
        cfg, tr = self.cfg, self.trainer
        total = cfg.total_iterations
        bar = None
        if self.progress:
            from tqdm import tqdm

            bar = tqdm(
                total=total,
                initial=tr.step,
                desc="v2g" if self.reg is not None else "baseline",
                dynamic_ncols=True,
            )
        try:
            while tr.step < total:
                if stop_at is not None and tr.step >= stop_at:
                    return
                r = self.round_at(tr.step)
                if r >= 0 and self.restored_round < r:
                    self.evaluate_point()  # the initial phase or round r - 1 is done
                    if r == 0:
                        self.save()  # the initial phase is done
                    t0 = time.perf_counter()
                    self.restore_progress = self._restore_progress(bar, r)
                    self.restore_round(r)
                    if self.on_restored is not None:
                        self.on_restored(r, time.perf_counter() - t0)
                    self.save()
                res = self.step_once()
                if bar is not None:
                    bar.update(1)
                    if res.step % 5 == 0:
                        bar.set_postfix(self._postfix(res), refresh=False)
                if res.step % cfg.loop.log_every == 0:
                    record = self._record(res)
                    self._log({**record, "views": list(self.last_views)})
                    if self.tb is not None:
                        self.tb.train(record)
                if cfg.loop.checkpoint_every and tr.step % cfg.loop.checkpoint_every == 0 and tr.step < total:
                    self.save()
            self.save()
            final = dataset_frame_model(tr.model, self.scene)
            write_ply(self.out_dir / "point_cloud.ply", final)
            if self.viewer_layout:
                self._write_viewer_layout(final)
            self.evaluate_point()
        finally:
            if bar is not None:
                bar.close()
            if self.tb is not None:
                self.tb.close()

    def _write_viewer_layout(self, model: GaussianModel) -> None:
        """graphdeco's model-folder layout (:mod:`..gs.viewer`), every camera of the scene in the dataset frame."""
        sc = self.scene
        w2c = (
            sc.w2c.double() if sc.normalization is None else sc.normalization.w2c_to_dataset(sc.w2c.double())
        )
        write_graphdeco_layout(
            self.out_dir,
            model,
            self.trainer.step,
            sc.names,
            sc.K,
            w2c,
            sc.width,
            sc.height,
            source_path=sc.root,
        )

    def evaluate_point(self) -> dict[str, float] | None:
        """Score the ``eval_views`` now (``score_views``) into ``log.jsonl`` and tensorboard; None without
        them."""
        if not self.eval_views or self.trainer.step in self._evaluated_steps:
            return None  # a resumed run does not score a step twice
        self._evaluated_steps.add(self.trainer.step)
        scores = self.score_views(self.trainer, self.scene, self.eval_views)
        self._log({"event": "eval", **scores})
        if self.tb is not None:
            self.tb.test(self.trainer.step, scores)
        return scores

    def _restore_progress(self, bar: Any, round_index: int) -> Callable[[int, int], None] | None:
        """Show ``round r: restoring clip k/n`` on the bar while a round's clips are restored."""
        if bar is None:
            return None
        name = bar.desc

        def show(k: int, n: int) -> None:
            bar.set_description_str(
                name if k >= n else f"{name} round {round_index}: restoring clip {k + 1}/{n}"
            )
            bar.refresh()

        return show

    @staticmethod
    def _postfix(res: StepResult) -> dict[str, Any]:
        post: dict[str, Any] = {"loss": f"{res.loss:.4f}", "psnr": f"{res.psnr:.2f}", "N": res.num_gaussians}
        if res.extra:
            post["v2g"] = f"{res.extra.get('raw_loss', 0.0):.3f}"
            post["w"] = f"{res.extra.get('weight', 0.0):.4f}"
            post["valid"] = f"{res.extra.get('valid_fraction', 0.0):.2f}"
        return post

    @staticmethod
    def _record(res: StepResult) -> dict[str, Any]:
        rec: dict[str, Any] = {
            "step": res.step,
            "loss": res.loss,
            "base_loss": res.base_loss,
            "view_losses": res.view_losses,
            "psnr": res.psnr,
            "gaussians": res.num_gaussians,
            **{k: v for k, v in res.densify.items() if v},
        }
        keys = (
            "raw_loss",
            "weight",
            "cap_scale",
            "term",
            "share",
            "valid_fraction",
            "skipped",
            "pair",
            "reused_render",
            "pseudo_frame",
            "effective_weight",
            *TRUST_INFO_KEYS,
        )
        if res.extra:
            rec["v2g"] = {k: res.extra.get(k) for k in keys if k in res.extra}
        return rec

    def _log(self, record: dict[str, Any]) -> None:
        record = {"step": self.trainer.step, **record}
        with open(self.out_dir / "log.jsonl", "a", encoding="utf-8") as f:
            f.write(json.dumps(record, default=str) + "\n")

    # -- checkpoints ------------------------------------------------------------------------------------------------
    @property
    def checkpoint_path(self) -> Path:
        return self.out_dir / CHECKPOINT_NAME

    def save(self) -> None:
        """Write the checkpoint atomically (see the module docstring for what it holds)."""
        save_checkpoint(
            self.checkpoint_path,
            {
                "config": self.cfg.to_dict(),
                "trainer": self.trainer.state_dict(),
                "real_gen": self.real_gen.get_state(),
                "pseudo_gen": self.pseudo_gen.get_state(),
                "perm": list(self._perm),
                "pseudo": self.pseudo.state_dict(),  # frames, cameras and cached target depths
                "restored_round": self.restored_round,
                "reg": None
                if self.reg is None
                else self.reg.state_dict(include_cache=True),  # resume needs no re-restore
                "init_method": self.init_method,
            },
        )

    def resume(self) -> None:
        """Load the run folder's checkpoint and continue from it (log lines after it are dropped).

        Raises:
            ConfigError: no checkpoint, a damaged one, or one written with another configuration (the message names
                the fix).
        """
        ck = load_checkpoint(self.checkpoint_path)
        if json.loads(json.dumps(ck["config"])) != json.loads(json.dumps(self.cfg.to_dict())):
            raise ConfigError(
                f"CoRefinement.resume: {self.checkpoint_path} was written with another configuration; resume with "
                "the run's own settings (see its config.json) or start a new run folder.",
                expected=ck["config"],
                actual=self.cfg.to_dict(),
            )
        if (ck["reg"] is None) != (self.reg is None):
            raise ConfigError(
                "CoRefinement.resume: the checkpoint's V2G setting differs from this run's (--no-v2g)."
            )
        self.trainer.load_state_dict(ck["trainer"])
        self.real_gen.set_state(ck["real_gen"])
        self.pseudo_gen.set_state(ck["pseudo_gen"])
        self._perm = [int(i) for i in ck["perm"]]
        pseudo = ck["pseudo"]
        if "depth_cache" in ck:  # written before PseudoViews held the depths: a flat buffer + "clip/t" depths
            pseudo = legacy_state_dict(pseudo, ck["depth_cache"])
        self.pseudo = PseudoViews()
        self.pseudo.load_state_dict(pseudo, depth_device=self.trainer.device)
        self.restored_round = int(ck["restored_round"])
        self.init_method = ck["init_method"]
        if self.reg is not None:
            self.reg.load_state_dict(ck["reg"])
        log = self.out_dir / "log.jsonl"
        if log.is_file():

            def kept(rec: dict[str, Any]) -> bool:
                # a restoration in the checkpoint is not redone (nor are its V2G pair counts)
                if rec.get("event") in ("restored", "v2g_pairs"):
                    return int(rec["round"]) <= self.restored_round
                if rec.get("event") == "eval":  # the scores of the checkpoint's own step are not redone
                    return int(rec["step"]) <= self.trainer.step
                return int(rec.get("step", 0)) < self.trainer.step

            keep, torn = [], 0
            for ln in log.read_text(encoding="utf-8", errors="replace").splitlines():
                try:
                    rec = json.loads(ln) if ln.strip() else None
                except ValueError:  # a line torn by a kill mid-write: after the checkpoint, so dropped anyway
                    torn += 1
                    continue
                if isinstance(rec, dict) and kept(rec):
                    keep.append(ln)
            if torn:
                warnings.warn(
                    f"CoRefinement.resume: dropped {torn} torn line(s) of {log}.",
                    RuntimeWarning,
                    stacklevel=2,
                )
            atomic_write_text(log, "".join(ln + "\n" for ln in keep))
            self._evaluated_steps = {
                int(r["step"]) for r in map(json.loads, keep) if r.get("event") == "eval"
            }
        if self.tb is not None:  # hide the events an earlier attempt wrote after the checkpoint
            self.tb = ScalarLog(self.out_dir, purge_step=self.trainer.step + 1)
