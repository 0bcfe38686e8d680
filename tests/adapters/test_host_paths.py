"""Paths the real hosts have: GenFusion's rotation mode (its own add_trainset), guidedvd's int which_train_view and
numpy c2ws, the hosts' own pseudo-view start, and the warnings that make silent no-ops loud."""

from __future__ import annotations

import warnings
from typing import Any

import pytest
import torch
from v2g.adapters import genfusion, viewcrafter
from v2g.adapters.base import HostAdapter, V2GAdapterWarning

import v2g
from v2g.errors import ConfigError

from . import loops
from .hosts import genfusion_like as gl
from .hosts import guidedvd_like as gv

V2G = None  # the manual-patch slot the genfusion double looks up in the module of an outpainter's class


@pytest.mark.slow
def test_genfusion_rotation_mode_captures_every_clip() -> None:
    """OutpaintRotation overrides add_trainset: install() wraps it too, one 16-frame clip per round reaches V2G."""
    run = loops.genfusion_family("genfusion", "install", outpaint_type="rotation")
    assert run.regularizer.clip_ids == ["r3/c0"] and run.adapter.clips_captured == 3
    assert gl.OutpaintRotation in run.adapter.capture_classes and run.regularizer.valid_updates > 10
    off = loops.genfusion_family("genfusion", "off", outpaint_type="rotation")
    assert run.depth_error() < off.depth_error()


def test_capture_once_when_an_override_calls_super() -> None:
    class Delegating(gl.OutpaintBase):
        def add_trainset(self, novel_views, repaired_rgb, repaired_depth, start_add_index):
            return super().add_trainset(novel_views, repaired_rgb, repaired_depth, start_add_index)

    adapter = genfusion.install(None, train_module=gl, outpaint_base=gl.OutpaintBase, regset=gl.RegSet)
    try:
        assert Delegating in adapter.capture_classes
        got = []
        adapter.clip_restored = lambda frames, cams, **meta: got.append(frames)  # type: ignore[method-assign]
        cams = loops.sc.look_cameras([0.0, 0.1, 0.2], 6, 8)
        outpaint = Delegating(gl.Scene(None, []), None, None)
        outpaint.add_trainset(
            [gl.info_from(cams, i) for i in range(3)], torch.rand(3, 3, 6, 8), torch.ones(1, 3, 6, 8), 0
        )
        assert len(got) == 1  # the wrapped base method ran inside the wrapped override: captured once
    finally:
        adapter.uninstall()
    assert "add_trainset" in vars(Delegating) and not getattr(
        vars(Delegating)["add_trainset"], "__v2g_adapter_patch__", False
    )


def test_explicit_start_iteration_overrides_the_host() -> None:
    recorder_steps = []

    class Count:
        @v2g.hookimpl
        def v2g_before_backward(self, base_loss: torch.Tensor) -> None:
            recorder_steps.append(float(base_loss))

    reg = v2g.V2GRegularizer(loops.V2G_CONFIG, teacher=loops.sc.OracleTeacher())
    adapter = genfusion.GenFusionAdapter(reg, start_iteration=15)
    adapter.plugin_manager.register(Count())
    assert adapter.active_start == 15
    adapter.host_start_iteration = 6  # what install() reads from the host: the explicit option wins
    assert adapter.active_start == 15
    for it in range(1, 21):
        adapter.step_term(torch.tensor(1.0, requires_grad=True), lambda c, g: None, iteration=it)
    assert len(recorder_steps) == 5 and reg.steps == 5
    with pytest.raises(ConfigError, match="start_iteration"):
        genfusion.GenFusionAdapter(start_iteration=-1)
    with pytest.raises(ConfigError, match="no_clip_warn_steps"):
        HostAdapter(no_clip_warn_steps=0)


def test_host_defaults_of_start_iteration() -> None:
    assert genfusion.GenFusionAdapter().active_start == 1000  # args.py --start_diffusion_iter
    assert viewcrafter.ViewCrafterAdapter().active_start == 2000  # arguments/__init__.py start_sample_pseudo
    assert HostAdapter().active_start == 0


def _capture_warnings(fn: Any) -> list[str]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", V2GAdapterWarning)
        fn()
    return [str(w.message) for w in caught if issubclass(w.category, V2GAdapterWarning)]


def test_reset_without_a_clip_warns_once_naming_the_capture_point() -> None:
    """A mode whose outpainter was defined after install() (its own add_trainset is not wrapped) captures nothing."""

    truth, train, rgb = loops.world()
    items = [
        {"cam_info": gl.info_from(train, i, tensor_size=False), "image": rgb[i].permute(1, 2, 0)}
        for i in range(len(train))
    ]
    model = loops.sc.GaussianModel(truth.clone())
    args = loops.SimpleNamespace(
        iterations=30,
        start_diffusion_iter=6,
        diffusion_every=12,
        diffusion_until=30,
        num_frames=16,
        overlap=4,
        lambda_reg=1.0,
        path_extent=0.8,
        path_poses=28,
        height=loops.H,
        width=loops.W,
        cx_shift=0.0,
        outpaint_type="late",
    )
    teacher = loops.sc.OracleTeacher()
    tm = gl.TrainManager(gl.Scene(model, items), args, gl.OracleRestorer(truth, teacher))
    adapter = genfusion.install(
        v2g.V2GRegularizer(loops.V2G_CONFIG, teacher=teacher),
        train_module=gl,
        outpaint_base=gl.OutpaintBase,
        regset=gl.RegSet,
        no_clip_warn_steps=5,
    )

    class Unwrapped(gl.OutpaintRotation):  # defined after install(): its own add_trainset is not wrapped
        def add_trainset(self, novel_views, repaired_rgb, repaired_depth, start_add_index):
            self.scene.regset.populate(
                [{"cam_info": novel_views[0], "image": repaired_rgb[:, 0].permute(1, 2, 0)}]
            )

    tm.outpainters = {"late": Unwrapped}
    try:
        messages = _capture_warnings(tm.run_with_repair)
    finally:
        adapter.uninstall()
    no_clip = [m for m in messages if "no restored clip has reached V2G since" in m]
    assert (
        len(no_clip) == 1 and "RegSet.clear" in no_clip[0] and "OutpaintRotation.add_trainset" in no_clip[0]
    )
    assert "outpaint_classes=" in no_clip[0]


def test_no_update_after_the_pseudo_phase_began_warns_once() -> None:
    """guidedvd installed on a class the host does not use: no clip ever arrives, V2G never updates."""

    class OtherWrapper:
        def preprocess_video_diffusion(self, which_train_view: int = 0) -> Any:
            return None

        def run_video_diffusion(self, point_cloud_render_results: Any, guidance_images: Any) -> Any:
            return None

    messages = _capture_warnings(
        lambda: loops.guidedvd(
            "install", install_options={"wrapper_cls": OtherWrapper, "no_update_warn_steps": 10}
        )
    )
    no_update = [m for m in messages if "has not updated once" in m]
    assert len(no_update) == 1
    assert f"after iteration {loops.GUIDEDVD_START}" in no_update[0]
    assert "ViewCrafterWrapper.run_video_diffusion was never called" in no_update[0]
    assert "wrapper_cls=" in no_update[0]


@pytest.mark.filterwarnings("ignore:.*the loss hook has never run:UserWarning")  # no training runs here
def test_guidedvd_resets_only_once_the_new_clip_is_extracted() -> None:
    """A failed diffusion leaves the previous clip in place: the reset comes with the new clip, not the trajectory."""
    truth, train, _ = loops.world(centred=True)
    fov_x, fov_y = v2g.adapters.conventions.fov_from_K(train.K[0], loops.H, loops.W)
    views = [gv.pseudo_camera(train.w2c[i], fov_x, fov_y, loops.W, loops.H) for i in range(len(train))]
    infos = [gv.TrainCameraInfo(i, v.R, v.T, fov_y, fov_x, loops.W, loops.H) for i, v in enumerate(views)]
    teacher = loops.sc.OracleTeacher()
    wrapper = gv.ViewCrafterWrapper(infos, gl.OracleRestorer(truth, teacher), loops.VIDEO_SIZE)
    reg = v2g.V2GRegularizer(loops.V2G_CONFIG, teacher=teacher)
    adapter = viewcrafter.install(reg, train_module=gv, wrapper_cls=gv.ViewCrafterWrapper)
    try:
        renders, _ = wrapper.preprocess_video_diffusion(0)
        wrapper.run_video_diffusion(renders, torch.zeros(25, 3, loops.H, loops.W))
        assert reg.clip_ids == ["r1/c0"] and adapter.round == 1
        wrapper.preprocess_video_diffusion(1)  # a new trajectory: nothing is dropped yet
        assert reg.clip_ids == ["r1/c0"] and adapter.round == 1
        broken = wrapper.restorer
        wrapper.restorer = lambda cams: (_ for _ in ()).throw(RuntimeError("out of memory"))
        with pytest.raises(RuntimeError, match="out of memory"):
            wrapper.run_video_diffusion(renders, torch.zeros(25, 3, loops.H, loops.W))
        assert reg.clip_ids == ["r1/c0"] and adapter.round == 1  # the old clip stays usable
        wrapper.restorer = broken
        wrapper.preprocess_video_diffusion(1)
        wrapper.run_video_diffusion(renders, torch.zeros(25, 3, loops.H, loops.W))
        assert reg.clip_ids == ["r2/c0"] and adapter.round == 2
    finally:
        adapter.uninstall()


def test_capture_guidedvd_accepts_numpy_c2ws_like_the_host() -> None:
    cams = loops.sc.look_cameras([-0.2, 0.0, 0.2], loops.H, loops.W, cx_shift=0.0)
    fov_x, fov_y = v2g.adapters.conventions.fov_from_K(cams.K[0], loops.H, loops.W)
    view = gv.pseudo_camera(cams.w2c[0], fov_x, fov_y, loops.W, loops.H)
    got = []
    adapter = viewcrafter.ViewCrafterAdapter()
    adapter.clip_restored = lambda frames, c, **meta: got.append((frames, c))  # type: ignore[method-assign]
    frames = torch.rand(3, 3, *loops.VIDEO_SIZE)
    adapter.capture_guidedvd(frames, cams.c2w.float().numpy(), view)
    out_frames, out_cams = got[0]
    assert out_frames.shape == (3, 3, loops.H, loops.W) and adapter.round == 1
    torch.testing.assert_close(out_cams.w2c, cams.w2c, atol=1e-5, rtol=0)
    torch.testing.assert_close(out_cams.K[0], cams.K[0], atol=1e-9, rtol=0)
    with pytest.raises(ConfigError, match="expected view to be a camera"):
        adapter.capture_guidedvd(frames, cams.c2w.numpy(), object())
