"""Adapter plumbing: exact patch/unpatch, the loss scope, lifecycle hooks, plugins, warnings and errors."""

from __future__ import annotations

import importlib
import math
import types

import numpy as np
import pytest
import torch
from v2g.adapters import _install, genfusion, gsfixer, gsplat, viewcrafter
from v2g.adapters.base import HostAdapter, V2GAdapterWarning

import v2g
from v2g.errors import ConfigError, ShapeError

from . import loops
from .hosts import genfusion_like as gl
from .hosts import guidedvd_like as gv
from .hosts import scene as sc
from .hosts.other_cameras import viewcrafter_pytorch3d_cameras


class Host:
    def method(self, x: int) -> int:
        return x + 1

    @staticmethod
    def static(x: int) -> int:
        return 2 * x

    @classmethod
    def klass(cls, x: int) -> str:
        return f"{cls.__name__}{x}"


class Child(Host):
    pass


def add_ten(original):
    return lambda *a, **k: original(*a, **k) + (10 if not isinstance(original(*a, **k), str) else "!")


class TestPatch:
    @pytest.mark.parametrize(
        "owner, name",
        [
            (Host, "method"),
            (Host, "static"),
            (Host, "klass"),
            (Child, "method"),
            (Child, "static"),
            (Child, "klass"),
        ],
    )
    def test_wrap_and_restore_exactly(self, owner, name) -> None:
        before = dict(vars(owner))
        call = lambda: getattr(owner(), name)(1)
        plain = call()
        inst = _install.Installation()
        inst.wrap(owner, name, add_ten)
        assert call() != plain and inst.active
        inst.uninstall()
        assert dict(vars(owner)) == before and call() == plain and not inst.active
        inst.uninstall()  # idempotent

    def test_module_function(self) -> None:
        module = types.ModuleType("host_module")
        module.f = lambda x: x
        original = module.f
        inst = _install.Installation()
        inst.wrap(module, "f", add_ten)
        assert module.f(1) == 11
        inst.uninstall()
        assert module.f is original

    def test_errors(self) -> None:
        with pytest.raises(ConfigError, match="has no attribute 'missing'"):
            _install.Patch(Host, "missing", add_ten)
        patch = _install.Patch(Host, "method", add_ten)
        with pytest.raises(ConfigError, match="already wrapped by a v2g adapter"):
            _install.Patch(Host, "method", add_ten)
        Host.method = lambda self, x: x  # someone else patches on top
        with pytest.raises(ConfigError, match="was replaced after the v2g adapter wrapped it"):
            patch.undo()
        Host.method = patch._installed
        patch.undo()
        module = types.ModuleType("m")
        module.value = 3
        with pytest.raises(ConfigError, match="is not callable"):
            _install.Patch(module, "value", add_ten)
        inst = _install.Installation()
        inst.wrap(Host, "static", add_ten)
        with pytest.raises(ConfigError, match="no attribute 'nope'"):
            inst.wrap(Host, "nope", add_ten)
        assert not inst.active and Host.static(2) == 4  # a failed install undoes what it did


class TestLossScope:
    def test_adds_term_to_scalar_backward_only(self) -> None:
        x = torch.tensor(2.0, requires_grad=True)
        seen = []

        def extra(loss):
            seen.append(float(loss.detach()))
            return 3.0 * x

        original = vars(torch.Tensor)["backward"]
        with _install.loss_scope(extra):
            (x * x).backward()
            assert float(x.grad) == 4.0 + 3.0
            x.grad = None
            (x * torch.ones(2)).backward(torch.ones(2))  # explicit gradient: untouched
            assert float(x.grad) == 2.0
            with _install.loss_scope(extra):  # nested: still one term
                x.grad = None
                (x * x).backward()
                assert float(x.grad) == 7.0
        assert vars(torch.Tensor)["backward"] is original and seen == [4.0, 4.0]
        x.grad = None
        (x * x).backward()
        assert float(x.grad) == 4.0

    def test_restored_after_exception(self) -> None:
        original = vars(torch.Tensor)["backward"]
        with pytest.raises(RuntimeError, match="boom"), _install.loss_scope(lambda loss: None):
            raise RuntimeError("boom")
        assert vars(torch.Tensor)["backward"] is original


class TestHostAdapter:
    def test_hooks_and_plugin(self) -> None:
        reg = v2g.V2GRegularizer(loops.V2G_CONFIG, teacher=sc.OracleTeacher())
        adapter = HostAdapter(reg)
        pm = adapter.plugin_manager
        assert pm.is_registered(reg) and pm.is_registered(adapter)
        pm.check_pending()
        assert float(adapter.loss(torch.tensor(1.0), lambda c, g: None)) == 0.0  # no clips: a zero
        with pytest.raises(ConfigError, match="no depth source"):
            adapter.loss(torch.tensor(1.0))
        assert pm.hook.v2g_render_depth(cameras=None, requires_grad=True) is None
        adapter.render_depth = lambda cams, grad: ("depth", grad)
        assert pm.hook.v2g_render_depth(cameras=None, requires_grad=False) == ("depth", False)
        assert HostAdapter(reg, plugin_manager=pm).plugin_manager is pm  # reg registered once
        with pytest.raises(ShapeError, match=r"expected frames of shape \(T, 3, H, W\)"):
            adapter.clip_restored(torch.zeros(2, 4, 4), None)
        with pytest.raises(ConfigError, match="expected cameras to be v2g.Cameras"):
            adapter.clip_restored(torch.zeros(2, 3, 4, 4), None)
        float_loss = adapter.loss(0.5, lambda c, g: None)
        assert isinstance(float_loss, torch.Tensor)

    def test_sparse_adam_warning_once(self) -> None:
        adapter = genfusion.GenFusionAdapter()
        model = sc.GaussianModel(sc.two_planes(4))
        model.optimizer_type = "sparse_adam"
        with pytest.warns(V2GAdapterWarning, match="SparseGaussianAdam"):
            adapter.remember(sc.render_2dgs, model, None, torch.zeros(3))
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("error")
            adapter.remember(sc.render_2dgs, sc.GaussianModel(sc.two_planes(4)), None, torch.zeros(3))

    def test_install_errors(self) -> None:
        adapter = genfusion.install(None, train_module=gl, outpaint_base=gl.OutpaintBase, regset=gl.RegSet)
        try:
            with pytest.raises(ConfigError, match="already installed"):
                adapter.install(train_module=gl, outpaint_base=gl.OutpaintBase, regset=gl.RegSet)
            with pytest.raises(ConfigError, match="already wrapped by a v2g adapter"):
                gsfixer.install(None, train_module=gl, outpaint_base=gl.OutpaintBase, regset=gl.RegSet)
        finally:
            adapter.uninstall()
        with pytest.raises(ConfigError, match="train_module has no 'Trainer'"):
            genfusion.install(
                None, train_module=gl, outpaint_base=gl.OutpaintBase, regset=gl.RegSet, trainer="Trainer"
            )

    def test_capture_errors(self) -> None:
        adapter = genfusion.GenFusionAdapter()
        views = [gl.info_from(sc.look_cameras([0.0, 0.1], 4, 6), i) for i in range(2)]
        with pytest.raises(ShapeError, match=r"repaired_rgb of shape \(3, T, H, W\)"):
            adapter.capture(views, torch.zeros(2, 4, 6, 3))
        with pytest.raises(ShapeError, match="3 frames but 2 cameras"):
            adapter.capture(views, torch.zeros(3, 3, 4, 6))
        with pytest.raises(ShapeError, match=r"repaired_rgb of shape \(T, H, W, 3\)"):
            gsfixer.GSFixerAdapter().capture(views, torch.zeros(2, 2, 4, 6))
        # GSFixer's own OutpaintRotation.add_trainset kept GenFusion's (3, T, H, W) layout: same frames either way
        frames = torch.rand(2, 3, 4, 6)
        a, b = gsfixer.GSFixerAdapter(), gsfixer.GSFixerAdapter()
        assert a.frames_from_host(frames.permute(0, 2, 3, 1)).equal(
            b.frames_from_host(frames.permute(1, 0, 2, 3))
        )


class TestViewCrafter:
    def test_official_viewcrafter_clips(self) -> None:
        """N = 3 views -> 2 clips of 25 frames over 49 poses; frame k of clip c is pose 24 c + k."""
        cams = sc.look_cameras(np.linspace(-0.5, 0.5, 49).tolist(), 9, 16)
        p3d = viewcrafter_pytorch3d_cameras(cams.c2w, cams.K[:, [0, 1], [0, 1]], cams.K[:, :2, 2], 9, 16)
        frames = torch.linspace(-1, 1, 50 * 18 * 32 * 3).reshape(50, 18, 32, 3)  # 2x the cameras' resolution
        reg = v2g.V2GRegularizer(loops.V2G_CONFIG, teacher=lambda a, b: torch.zeros(a.shape[0], 2, 18, 32))
        adapter = viewcrafter.ViewCrafterAdapter(reg)
        assert adapter.capture_pytorch3d(frames, p3d) == ["r0/c0", "r0/c1"]
        assert adapter.clip_meta["r0/c1"] == {"train_view_frame": 0}
        ids = []
        pm = adapter.plugin_manager

        class Rec:
            @v2g.hookimpl
            def v2g_clip_restored(self, frames, cameras, clip_id):
                ids.append((clip_id, frames, cameras))

        pm.register(Rec())
        adapter.capture_pytorch3d(frames, p3d)
        _, f1, c1 = ids[1]
        torch.testing.assert_close(c1.w2c, cams.w2c[24:49], atol=1e-9, rtol=0)
        torch.testing.assert_close(c1.K, cams.resize(18, 32).K[24:49], atol=1e-9, rtol=0)
        torch.testing.assert_close(f1, (frames[25:50].permute(0, 3, 1, 2) + 1) / 2)

    def test_clip_split_errors(self) -> None:
        cams = sc.look_cameras([0.0] * 49, 4, 4)
        with pytest.raises(ShapeError, match=r"expected frames \(C\*25, 3, H, W\)"):
            viewcrafter.viewcrafter_clips(torch.zeros(26, 3, 4, 4), cams)
        with pytest.raises(ShapeError, match="2 clips of 25 frames need 49 poses, got 48"):
            viewcrafter.viewcrafter_clips(torch.zeros(50, 3, 4, 4), cams[list(range(48))])
        adapter = viewcrafter.ViewCrafterAdapter()
        with pytest.raises(ShapeError, match=r"\(T, H, W, 3\) \(ViewCrafter's HWC\)"):
            adapter.capture_pytorch3d(torch.zeros(25, 3, 4, 4), None)
        with pytest.raises(ShapeError, match=r"expected frames of shape \(T, 3, h, w\)"):
            adapter.capture_video(torch.zeros(2, 4, 4, 3), torch.eye(4).expand(2, 4, 4), torch.eye(3), (4, 4))
        with pytest.raises(ShapeError, match=r"expected c2ws of shape \(2, 4, 4\)"):
            adapter.capture_video(torch.zeros(2, 3, 4, 4), torch.eye(4).expand(3, 4, 4), torch.eye(3), (4, 4))
        with pytest.raises(ConfigError, match="pseudo stack is empty"):
            adapter.capture_pseudo_stack([])

    def test_pseudo_stack_capture(self) -> None:
        cams = sc.look_cameras([0.0, 0.1, 0.2], 8, 12)
        fov_x, fov_y = v2g.adapters.conventions.fov_from_K(cams.K[0], 8, 12)
        stack = [gv.pseudo_camera(cams.w2c[i], fov_x, fov_y, 12, 8, torch.rand(3, 8, 12)) for i in range(3)]
        got = []
        adapter = viewcrafter.ViewCrafterAdapter()

        class Rec:
            @v2g.hookimpl
            def v2g_clip_restored(self, frames, cameras, clip_id):
                got.append((frames, cameras))

        adapter.plugin_manager.register(Rec())
        adapter.capture_pseudo_stack(stack)
        torch.testing.assert_close(got[0][0], torch.stack([s.pseudo_gt for s in stack]))
        torch.testing.assert_close(got[0][1].w2c, cams.w2c, atol=1e-6, rtol=0)
        torch.testing.assert_close(got[0][1].K, cams.K, atol=1e-4, rtol=0)

    def test_install_extractor_errors(self) -> None:
        with pytest.raises(ConfigError, match="cannot tell the camera_traj_c2ws"):
            viewcrafter._default_c2ws((torch.zeros(3, 4, 4), torch.zeros(3, 4, 4)))
        with pytest.raises(ConfigError, match="cannot tell the restored frames"):
            viewcrafter._default_frames(("x",))
        with pytest.raises(ConfigError, match="neither a training-view index nor a camera.*pass intrinsics="):
            viewcrafter._default_intrinsics(types.SimpleNamespace(train_cams=[]), "view3")
        with pytest.raises(ConfigError, match=r"no train_cams\[5\].*pass intrinsics="):
            viewcrafter._default_intrinsics(types.SimpleNamespace(train_cams=[]), 5)
        adapter = viewcrafter.install(None, train_module=gv, wrapper_cls=gv.ViewCrafterWrapper)
        try:
            with pytest.raises(ConfigError, match="ran before preprocess_video_diffusion"):
                wrapper = gv.ViewCrafterWrapper([], lambda cams: torch.zeros(1, 3, 4, 4), (4, 4))
                wrapper._trajectory, wrapper._fov = (
                    torch.eye(4, dtype=torch.float64).expand(25, 4, 4),
                    (1.0, 1.0),
                )
                wrapper.run_video_diffusion(None, torch.zeros(25, 3, 4, 4))
        finally:
            adapter.uninstall()

    def test_default_intrinsics_from_which_train_view(self) -> None:
        """guidedvd passes an int index into wrapper.train_cams (CameraInfo: FovX, FovY, width, height); a camera
        object works too. K is centred with the view's FoV at its size, as the host's PseudoCamera."""
        fov_x, fov_y, h, w = 1.1, 0.8, 30, 41
        expected = torch.tensor(
            [[w / (2 * math.tan(fov_x / 2)), 0, w / 2], [0, h / (2 * math.tan(fov_y / 2)), h / 2], [0, 0, 1]],
            dtype=torch.float64,
        )
        wrapper = types.SimpleNamespace(
            train_cams=[None, gv.TrainCameraInfo(1, np.eye(3), np.zeros(3), fov_y, fov_x, w, h)]
        )
        camera = gv.pseudo_camera(torch.eye(4, dtype=torch.float64), fov_x, fov_y, w, h)
        for args, kwargs in [
            ((1,), {}),
            ((np.int64(1),), {}),
            ((torch.tensor(1),), {}),
            ((), {"which_train_view": 1}),
            ((camera,), {}),
        ]:
            K, got_h, got_w = viewcrafter._default_intrinsics(wrapper, *args, **kwargs)
            assert (got_h, got_w) == (h, w)
            torch.testing.assert_close(K, expected, rtol=0, atol=1e-12)


def test_gsplat_adapter_and_runner() -> None:
    model = sc.GaussianModel(sc.two_planes(4))

    class Runner:
        def __init__(self) -> None:
            self.splats = {"means": model.get_xyz}

        def rasterize_splats(self, camtoworlds, Ks, width, height, render_mode):
            out = sc.RENDERER(
                model.get_xyz,
                model._rotation,
                model._scaling,
                model.get_opacity,
                model._color,
                torch.linalg.inv(camtoworlds),
                Ks,
                width,
                height,
            )
            return torch.cat([out.rgb, out.depth], 1).permute(0, 2, 3, 1), out.alpha.permute(0, 2, 3, 1), {}

    fn = gsplat.render_depth_from_runner(Runner())
    depth, _alpha = fn(sc.look_cameras([0.0], 12, 16), True)
    assert depth.shape == (1, 1, 12, 16) and depth.requires_grad
    assert gsplat.GsplatAdapter().host == "gsplat"


@pytest.mark.parametrize("module", ["genfusion", "gsfixer", "viewcrafter", "graphdeco", "gsplat"])
def test_modules_are_plugins_without_pending_hooks(module: str) -> None:
    """What the `v2g` entry-point group registers: the adapter modules (importing them loads no host code)."""
    pm = v2g.get_plugin_manager(autoload=False)
    pm.register(importlib.import_module(f"v2g.adapters.{module}"), name=module)
    pm.check_pending()
    assert pm.get_plugin(module) is not None


def test_import_v2g_does_not_import_adapters() -> None:
    import subprocess
    import sys

    code = "import sys, v2g; print(any(m.startswith('v2g.adapters') for m in sys.modules))"
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        env={"V2G_DISABLE_PLUGIN_AUTOLOAD": "1", "PATH": ""},
    )
    assert out.stdout.strip() == "False"
