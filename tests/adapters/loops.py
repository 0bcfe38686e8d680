"""Miniature host runs for the adapter tests: one world, three host styles, with or without the adapter installed."""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import torch
from v2g.adapters import genfusion, gsfixer, viewcrafter

import v2g

from .hosts import genfusion_like as gl
from .hosts import gsfixer_like as gx
from .hosts import guidedvd_like as gv
from .hosts import scene as sc

H, W = 24, 32
CX_SHIFT = 2.0
GSFIXER_CAMERA_SIZE = (30, 45)  # GSFixer: full-resolution cameras, restored frames at (H, W)
VIDEO_SIZE = (20, 28)  # guidedvd: the video model's resolution, below the training size
# The paper's method (V2GConfig.paper: raw pixels, no trust gates, no reliability weight) with a large lambda and no
# warm-up, because these runs are tens of steps long (the cap still applies). On these 24 x 32 blurred oracle clips
# the trust gate finds the perturbed geometry explains the frames about as well as the teacher and drops (nearly)
# every pixel; the loops test the adapters' wiring, the gates are tested in tests/core.
V2G_CONFIG = v2g.V2GConfig.paper(lambda_v2g=10.0, warmup_updates=0)
GUIDEDVD_CONFIG = V2G_CONFIG


@dataclass
class Run:
    model: sc.GaussianModel
    truth: sc.Splats
    host: Any
    teacher: sc.OracleTeacher
    regularizer: v2g.V2GRegularizer | None = None
    adapter: Any = None
    counts: dict[str, int] | None = None

    def params(self) -> list[torch.Tensor]:
        return [p.detach().clone() for p in self.model.parameters()]

    def depth_error(self) -> float:
        return sc.depth_error(self.model, self.truth, EVAL_CAMERAS)


EVAL_CAMERAS = sc.look_cameras([-0.6, -0.2, 0.2, 0.6], H, W, z=-0.1, cx_shift=CX_SHIFT)


def world(
    *, centred: bool = False, full_size: tuple[int, int] = (H, W)
) -> tuple[sc.Splats, v2g.Cameras, Any]:
    truth = sc.textured_room()
    train = sc.look_cameras([-0.35, 0.35], *full_size, cx_shift=0.0 if centred else CX_SHIFT)
    rgb, _, _ = sc.render_truth(truth, train)
    return truth, train, rgb


MODES = ("off", "install", "manual")


def _attach(
    run: Run,
    mode: str,
    module: Any,
    adapter_cls: Any,
    install: Any,
    plugins: tuple[Any, ...],
    drift_guard: Any,
    start_iteration: int,
    config: v2g.V2GConfig = V2G_CONFIG,
) -> None:
    """Adds V2G the way ``mode`` says: not at all, ``install()`` (run-time wrapping) or the manual patch."""
    if mode not in MODES:
        raise ValueError(mode)
    if mode == "off":
        return
    run.regularizer = v2g.V2GRegularizer(config, teacher=run.teacher)
    if mode == "install":
        run.adapter = install(run.regularizer, drift_guard=drift_guard)
    else:
        # the manual patch passes the host's own start (the guide: start_iteration=args.start_...)
        run.adapter = adapter_cls(run.regularizer, drift_guard=drift_guard, start_iteration=start_iteration)
        module.V2G = run.adapter
    for plugin in plugins:
        run.adapter.plugin_manager.register(plugin)


def _detach(run: Run, module: Any) -> None:
    module.V2G = None
    if run.adapter is not None:
        run.adapter.uninstall()


def genfusion_family(
    host: str,
    mode: str = "off",
    *,
    iterations: int = 24,
    every: int = 6,
    seed: int = 1,
    drift_guard: Any = None,
    plugins: tuple[Any, ...] = (),
    outpaint_type: str = "sparse",
) -> Run:
    """GenFusion (2DGS, 16-frame overlapping clips at the camera size) or GSFixer (dr_aa, 49-frame clips at a
    lower resolution than the full-resolution cameras)."""
    module, adapter_module = (gl, genfusion) if host == "genfusion" else (gx, gsfixer)
    full = (
        (H, W) if host == "genfusion" else GSFIXER_CAMERA_SIZE
    )  # GSFixer: restored frames smaller than the cameras
    truth, train, rgb = world(full_size=full)
    items = [
        {"cam_info": gl.info_from(train, i, tensor_size=False), "image": rgb[i].permute(1, 2, 0)}
        for i in range(len(train))
    ]
    model = sc.GaussianModel(sc.perturb_depth(truth, torch.zeros(3), 0.25, seed=seed), lr_means=0.01)
    teacher = sc.OracleTeacher()
    restorer = gl.OracleRestorer(truth, teacher, size=None if host == "genfusion" else (H, W))
    args = SimpleNamespace(
        iterations=iterations,
        start_diffusion_iter=every,
        diffusion_every=every,
        diffusion_until=iterations,
        num_frames=16,
        overlap=4,
        lambda_reg=1.0,
        path_extent=0.8,
        path_poses=28 if host == "genfusion" else 17,
        height=full[0],
        width=full[1],
        cx_shift=CX_SHIFT,
        clips_per_round=1,
        outpaint_type=outpaint_type,
    )
    tm = module.TrainManager(module.Scene(model, items), args, restorer)
    run = Run(model, truth, tm, teacher)
    adapter_cls = genfusion.GenFusionAdapter if host == "genfusion" else gsfixer.GSFixerAdapter
    _attach(
        run,
        mode,
        module,
        adapter_cls,
        lambda reg, **kw: adapter_module.install(
            reg, train_module=module, outpaint_base=module.OutpaintBase, regset=module.RegSet, **kw
        ),
        plugins,
        drift_guard,
        args.start_diffusion_iter,
    )
    try:
        tm.run_with_repair()
    finally:
        _detach(run, module)
    return run


GUIDEDVD_START = 3  # start_sample_pseudo of the miniature guidedvd loop (the host's default is 2000)


def guidedvd(
    mode: str = "off",
    *,
    iterations: int = 24,
    every: int = 8,
    seed: int = 1,
    plugins: tuple[Any, ...] = (),
    install_options: dict[str, Any] | None = None,
) -> Run:
    """guidedvd-style ViewCrafter loop: 25-frame clips at a video resolution below the training size."""
    truth, train, rgb = world(centred=True)
    fov_x, fov_y = v2g.adapters.conventions.fov_from_K(train.K[0], H, W)
    train_cams = [gv.pseudo_camera(train.w2c[i], fov_x, fov_y, W, H) for i in range(len(train))]
    infos = [gv.TrainCameraInfo(i, c.R, c.T, fov_y, fov_x, W, H) for i, c in enumerate(train_cams)]
    model = sc.GaussianModel(sc.perturb_depth(truth, torch.zeros(3), 0.25, seed=seed), lr_means=0.01)
    teacher = sc.OracleTeacher()
    wrapper = gv.ViewCrafterWrapper(infos, gl.OracleRestorer(truth, teacher), video_size=VIDEO_SIZE)
    args = SimpleNamespace(
        iterations=iterations,
        guidance_vd_iter=every,
        end_sample_pseudo=iterations,
        start_sample_pseudo=GUIDEDVD_START,
        sample_pseudo_interval=1,
        pseudo_cam_weight=0.5,
        seed=0,
    )
    run = Run(model, truth, None, teacher)
    options = {"wrapper_cls": gv.ViewCrafterWrapper, **(install_options or {})}
    _attach(
        run,
        mode,
        gv,
        viewcrafter.ViewCrafterAdapter,
        lambda reg, **kw: viewcrafter.install(reg, train_module=gv, **options, **kw),
        plugins,
        None,
        GUIDEDVD_START,
        GUIDEDVD_CONFIG,
    )
    try:
        run.counts = gv.training(model, train_cams, list(rgb), wrapper, args)
    finally:
        _detach(run, gv)
    return run
