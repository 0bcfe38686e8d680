"""Camera conversion: host doubles project known points through the host's formula and through v2g.Cameras."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from v2g.adapters import conventions as cv

import v2g
from v2g.errors import ConfigError, ShapeError

from .conftest import points_in_front, w2c_from
from .hosts import graphdeco as gd
from .hosts.other_cameras import (
    CameraInfo,
    nerfstudio_cameras,
    nerfstudio_pixels,
    pytorch3d_pixels,
    viewcrafter_pytorch3d_cameras,
)

TOL_PX = 1e-4


def v2g_pixels(cams: v2g.Cameras, points: torch.Tensor, index: int = 0) -> torch.Tensor:
    uv, z = cams[index].project(points.double())
    assert bool((z > 0).all())
    return uv[0]


def make_info(
    w2c: np.ndarray, K: np.ndarray, width: int, height: int, *, batched: bool = False
) -> CameraInfo:
    if batched:  # DataLoader-collated train item: [1, ...] torch tensors, sizes as (1,) tensors
        return CameraInfo(
            torch.tensor([0]),
            torch.tensor([0]),
            torch.tensor(K)[None],
            torch.tensor(w2c)[None],
            "",
            "",
            torch.tensor([width]),
            torch.tensor([height]),
        )
    return CameraInfo(0, 0, K, w2c, "", "", torch.tensor(width), torch.tensor(height))


class TestGraphdeco:
    @pytest.mark.parametrize("cxcy", [None, (40.0, 23.0), (21.5, 30.25)])
    def test_projection_matches_rasterizer(self, pose: np.ndarray, cxcy: tuple[float, float] | None) -> None:
        width, height = 64, 48
        cam = gd.GraphdecoCamera(pose[:3, :3].T, pose[:3, 3], 1.1, 0.9, width, height, cxcy=cxcy)
        points = points_in_front(pose)
        expected = gd.rasterizer_pixels(cam, points)
        got = v2g_pixels(cv.cameras_from_graphdeco(cam), points)
        # float32 matrices, as the host stores them: agreement is limited by their rounding, far below 1e-4 px
        torch.testing.assert_close(got, expected, atol=TOL_PX, rtol=0)

    def test_centred_K_is_fov_formula(self, pose: np.ndarray) -> None:
        cam = gd.GraphdecoCamera(pose[:3, :3].T, pose[:3, 3], 1.1, 0.9, 64, 48)
        K = cv.cameras_from_graphdeco(cam).K[0]
        torch.testing.assert_close(K, cv.K_from_fov(1.1, 0.9, 48, 64), atol=1e-4, rtol=0)
        assert K[0, 2].item() == pytest.approx(32.0, abs=1e-5) and K[1, 2].item() == pytest.approx(
            24.0, abs=1e-5
        )

    def test_reads_world_view_transform_not_R_T(self, pose: np.ndarray) -> None:
        """With trans/scale the pose differs from (R, T); only world_view_transform is what the rasterizer uses."""
        cam = gd.GraphdecoCamera(
            pose[:3, :3].T, pose[:3, 3], 1.0, 0.8, 64, 48, trans=np.array([0.3, -0.1, 0.2]), scale=1.5
        )
        points = points_in_front(torch.as_tensor(cam.world_view_transform).double().T.numpy())
        got = v2g_pixels(cv.cameras_from_graphdeco(cam), points)
        torch.testing.assert_close(got, gd.rasterizer_pixels(cam, points), atol=TOL_PX, rtol=0)
        naive = v2g.Cameras(cv.K_from_fov(1.0, 0.8, 48, 64), torch.tensor(pose), 48, 64)
        assert (v2g_pixels(naive, points) - got).abs().max() > 1.0

    def test_resized_frames(self, pose: np.ndarray) -> None:
        """A host that bilinearly resizes the render (align_corners=False) maps u to u * w / W exactly."""
        cam = gd.GraphdecoCamera(pose[:3, :3].T, pose[:3, 3], 1.2, 0.95, 80, 60, cxcy=(37.0, 33.0))
        points = points_in_front(pose)
        expected = gd.rasterizer_pixels(cam, points) * torch.tensor([48 / 80, 36 / 60], dtype=torch.float64)
        got = v2g_pixels(cv.cameras_from_graphdeco([cam, cam], size=(36, 48)), points, index=1)
        torch.testing.assert_close(got, expected, atol=TOL_PX, rtol=0)

    def test_graphdeco_view_round_trip(self, pose: np.ndarray) -> None:
        K = torch.tensor([[70.0, 0.0, 29.0], [0.0, 66.0, 27.5], [0.0, 0.0, 1.0]], dtype=torch.float64)
        cams = v2g.Cameras(K, torch.tensor(pose), 48, 64)
        view = cv.graphdeco_view(cams, dtype=torch.float64)
        points = points_in_front(pose)
        torch.testing.assert_close(
            gd.rasterizer_pixels(view, points), v2g_pixels(cams, points), atol=1e-8, rtol=0
        )
        back = cv.cameras_from_graphdeco(view)
        torch.testing.assert_close(back.K, cams.K, atol=1e-9, rtol=0)
        torch.testing.assert_close(back.w2c, cams.w2c, atol=1e-9, rtol=0)
        torch.testing.assert_close(view.camera_center, cams.centers[0], atol=1e-9, rtol=0)
        assert view.FoVx == pytest.approx(2 * math.atan(64 / 140))

    def test_matches_host_camera_built_from_camera_info(self, pose: np.ndarray) -> None:
        """SampleCamera(CameraInfo) and cameras_from_camera_info(CameraInfo) give the same pixels."""
        K = np.array([[55.0, 0.0, 40.5], [0.0, 57.0, 19.0], [0.0, 0.0, 1.0]])
        cam = gd.camera_from_w2c_K(pose, K, 64, 48)
        points = points_in_front(pose)
        from_info = v2g_pixels(cv.cameras_from_camera_info(make_info(pose, K, 64, 48)), points)
        torch.testing.assert_close(from_info, gd.rasterizer_pixels(cam, points), atol=TOL_PX, rtol=0)

    @settings(max_examples=25, deadline=None, derandomize=True)
    @given(
        yaw=st.floats(-3.1, 3.1),
        pitch=st.floats(-1.2, 1.2),
        roll=st.floats(-3.1, 3.1),
        fov=st.floats(0.4, 1.8),
        dx=st.floats(-15, 15),
        dy=st.floats(-10, 10),
    )
    def test_property_random_cameras(
        self, yaw: float, pitch: float, roll: float, fov: float, dx: float, dy: float
    ) -> None:
        pose = w2c_from(yaw, pitch, roll, (0.5, -1.0, 2.0))
        cam = gd.GraphdecoCamera(
            pose[:3, :3].T, pose[:3, 3], fov, fov * 0.75, 64, 48, cxcy=(32 + dx, 24 + dy)
        )
        points = points_in_front(pose, n=20, seed=1)
        got = v2g_pixels(cv.cameras_from_graphdeco(cam), points)
        torch.testing.assert_close(got, gd.rasterizer_pixels(cam, points), atol=TOL_PX, rtol=0)

    def test_errors(self, pose: np.ndarray) -> None:
        cam = gd.GraphdecoCamera(pose[:3, :3].T, pose[:3, 3], 1.1, 0.9, 64, 48)
        wrong = SimpleNamespace(**vars(cam))
        wrong.world_view_transform = cam.world_view_transform.T
        with pytest.raises(ConfigError, match="not in graphdeco's transposed"):
            cv.cameras_from_graphdeco(wrong)
        wrong = SimpleNamespace(**vars(cam))
        wrong.full_proj_transform = cam.full_proj_transform.T
        with pytest.raises(ConfigError, match="not world_view_transform @ a graphdeco projection"):
            cv.cameras_from_graphdeco(wrong)
        with pytest.raises(ConfigError, match="has no full_proj_transform"):
            cv.cameras_from_graphdeco(SimpleNamespace(world_view_transform=cam.world_view_transform))
        with pytest.raises(ConfigError, match="neither image_height/image_width nor height/width"):
            cv.cameras_from_graphdeco(
                SimpleNamespace(
                    world_view_transform=cam.world_view_transform, full_proj_transform=cam.full_proj_transform
                )
            )
        small = gd.GraphdecoCamera(pose[:3, :3].T, pose[:3, 3], 1.1, 0.9, 32, 24)
        with pytest.raises(ShapeError, match="different image sizes"):
            cv.cameras_from_graphdeco([cam, small])
        with pytest.raises(ConfigError, match="at least one camera"):
            cv.cameras_from_graphdeco([])
        bad = SimpleNamespace(**vars(cam))
        bad.world_view_transform = torch.eye(3)
        with pytest.raises(ShapeError, match=r"world_view_transform of shape \(4, 4\)"):
            cv.cameras_from_graphdeco(bad)
        with pytest.raises(ConfigError, match="expected v2g.Cameras"):
            cv.graphdeco_view(cam)


class TestCameraInfo:
    @pytest.mark.parametrize("batched", [False, True])
    def test_fields_taken_as_they_are(self, pose: np.ndarray, batched: bool) -> None:
        K = np.array([[60.0, 0.0, 12.0], [0.0, 61.0, 40.0], [0.0, 0.0, 1.0]])  # crop-shifted principal point
        cams = cv.cameras_from_camera_info([make_info(pose, K, 64, 48, batched=batched)] * 2)
        assert (cams.height, cams.width, len(cams)) == (48, 64, 2)
        torch.testing.assert_close(cams.K[1], torch.tensor(K))
        torch.testing.assert_close(cams.w2c[1], torch.tensor(pose))

    def test_gsfixer_full_resolution_cameras_resized(self, pose: np.ndarray) -> None:
        """GSFixer: 480 x 720 frames, CameraInfo at 822 x 1237 (aspect changes: separate sx, sy)."""
        K = np.array([[1100.0, 0.0, 618.5], [0.0, 1098.0, 411.0], [0.0, 0.0, 1.0]])
        cams = cv.cameras_from_camera_info(make_info(pose, K, 1237, 822), size=(480, 720))
        points = points_in_front(pose)
        cam = gd.camera_from_w2c_K(pose, K, 1237, 822)
        expected = gd.rasterizer_pixels(cam, points) * torch.tensor(
            [720 / 1237, 480 / 822], dtype=torch.float64
        )
        torch.testing.assert_close(
            v2g_pixels(cams, points), expected, atol=TOL_PX * 10, rtol=0
        )  # float32 host
        exact = torch.tensor(K) * torch.tensor([[720 / 1237], [480 / 822], [1.0]], dtype=torch.float64)
        torch.testing.assert_close(cams.K[0], exact)

    def test_camera_info_kwargs_round_trip(self, pose: np.ndarray) -> None:
        K = np.array([[60.0, 0.0, 30.0], [0.0, 60.0, 20.0], [0.0, 0.0, 1.0]])
        cams = cv.cameras_from_camera_info(make_info(pose, K, 64, 48))
        info = CameraInfo(uid=0, colmapid=0, image_name="", image_path="", **cv.camera_info_kwargs(cams))
        np.testing.assert_array_equal(info.K, K)
        np.testing.assert_array_equal(info.w2c, pose)
        assert (info.width, info.height) == (64, 48)

    def test_errors(self, pose: np.ndarray) -> None:
        with pytest.raises(ConfigError, match="has no field 'K'"):
            cv.cameras_from_camera_info(SimpleNamespace(w2c=pose, width=4, height=4))
        with pytest.raises(ShapeError, match=r"K of shape \(3, 3\)"):
            cv.cameras_from_camera_info(make_info(pose, np.eye(4), 64, 48))
        with pytest.raises(ShapeError, match="to hold one number"):
            cv.cameras_from_camera_info(
                make_info(pose, np.eye(3), 64, 48)._replace(width=torch.tensor([1, 2]))
            )
        with pytest.raises(ConfigError, match="expected width to be a number"):
            cv.cameras_from_camera_info(make_info(pose, np.eye(3), 64, 48)._replace(width="wide"))
        with pytest.raises(ShapeError, match="to be an array or tensor"):
            cv.cameras_from_camera_info(make_info(pose, np.eye(3), 64, 48)._replace(K=object()))
        with pytest.raises(ConfigError, match="positive size"):
            cv.cameras_from_camera_info(make_info(pose, np.eye(3), 64, 48), size=(0, 10))
        with pytest.raises(ConfigError, match="at least one CameraInfo"):
            cv.cameras_from_camera_info([])


class TestPyTorch3D:
    def _c2ws(self) -> torch.Tensor:
        poses = [w2c_from(0.1 * k, -0.05 * k, 0.02, (0.2 * k, -0.1, 1.5)) for k in range(3)]
        return torch.tensor(np.stack([np.linalg.inv(p) for p in poses]))

    @pytest.mark.parametrize("in_ndc", [False, True])
    def test_projection_matches_pytorch3d(self, in_ndc: bool) -> None:
        c2ws = self._c2ws()
        focals = torch.tensor(
            [[300.0, 300.0], [310.0, 305.0], [320.0, 318.0]], dtype=torch.float64
        )  # interpolated
        pps = torch.tensor([[256.0, 144.0], [250.5, 150.0], [262.0, 139.0]], dtype=torch.float64)
        cams = viewcrafter_pytorch3d_cameras(c2ws, focals, pps, 288, 512, in_ndc=in_ndc)
        ours = cv.cameras_from_pytorch3d(cams)
        for i in range(3):
            w2c = torch.linalg.inv(c2ws[i]).numpy()
            points = points_in_front(w2c, seed=i)
            expected = pytorch3d_pixels(cams, i, points, 288, 512)
            torch.testing.assert_close(v2g_pixels(ours, points, i), expected, atol=TOL_PX, rtol=0)
            torch.testing.assert_close(ours.w2c[i], torch.tensor(w2c), atol=1e-12, rtol=0)

    def test_video_resolution(self) -> None:
        """ViewCrafter: K at DUSt3R's 288 x 512, frames at 576 x 1024: exactly twice the pixel coordinates."""
        c2ws = self._c2ws()
        focals = torch.full((3, 2), 300.0, dtype=torch.float64)
        pps = torch.tensor([[256.0, 144.0]] * 3, dtype=torch.float64)
        cams = viewcrafter_pytorch3d_cameras(c2ws, focals, pps, 288, 512)
        ours = cv.cameras_from_pytorch3d(cams, size=(576, 1024))
        points = points_in_front(torch.linalg.inv(c2ws[2]).numpy())
        torch.testing.assert_close(
            v2g_pixels(ours, points, 2), 2 * pytorch3d_pixels(cams, 2, points, 288, 512), atol=TOL_PX, rtol=0
        )

    def test_w2c_formula_and_errors(self) -> None:
        cams = viewcrafter_pytorch3d_cameras(
            self._c2ws(),
            torch.full((3, 1), 300.0, dtype=torch.float64),
            torch.tensor([[256.0, 144.0]] * 3, dtype=torch.float64),
            288,
            512,
        )
        w2c = cv.pytorch3d_to_w2c(cams.R, cams.T)
        flip = torch.diag(torch.tensor([-1.0, -1.0, 1.0], dtype=torch.float64))
        torch.testing.assert_close(w2c[:, :3, :3], flip @ cams.R.transpose(1, 2))
        with pytest.raises(ShapeError, match=r"expected R \(B, 3, 3\) and T \(B, 3\)"):
            cv.pytorch3d_to_w2c(cams.R, cams.T[:, :2])
        no_size = SimpleNamespace(
            R=cams.R, T=cams.T, focal_length=cams.focal_length, principal_point=cams.principal_point
        )
        with pytest.raises(ConfigError, match="carry no image_size"):
            cv.cameras_from_pytorch3d(no_size)
        assert cv.cameras_from_pytorch3d(no_size, image_size=(288, 512)).width == 512
        with pytest.raises(ConfigError, match="has no focal_length"):
            cv.cameras_from_pytorch3d(SimpleNamespace(R=cams.R, T=cams.T))
        bad = SimpleNamespace(**{**vars(no_size), "principal_point": torch.zeros(3, 3)})
        with pytest.raises(ShapeError, match=r"principal_point of shape \(3, 2\)"):
            cv.cameras_from_pytorch3d(bad, image_size=(288, 512))
        mixed = SimpleNamespace(
            **{**vars(no_size), "image_size": torch.tensor([[288, 512], [288, 512], [10, 10]])}
        )
        with pytest.raises(ShapeError, match="different image sizes"):
            cv.cameras_from_pytorch3d(mixed)


class TestNerfstudioAndGsplat:
    def test_nerfstudio_projection(self, pose: np.ndarray) -> None:
        c2w_cv = np.linalg.inv(pose)
        c2w_gl = c2w_cv @ np.diag([1.0, -1.0, -1.0, 1.0])
        cams = nerfstudio_cameras(torch.tensor(c2w_gl)[None], 70.0, 68.0, 30.5, 25.0, 48, 64)
        points = points_in_front(pose)
        ours = cv.cameras_from_nerfstudio(cams)
        torch.testing.assert_close(
            v2g_pixels(ours, points), nerfstudio_pixels(cams, 0, points), atol=TOL_PX, rtol=0
        )
        half = cv.cameras_from_nerfstudio(cams, size=(24, 32))
        torch.testing.assert_close(
            v2g_pixels(half, points), nerfstudio_pixels(cams, 0, points) / 2, atol=TOL_PX, rtol=0
        )

    def test_gsplat(self, pose: np.ndarray) -> None:
        K = torch.tensor([[60.0, 0.0, 31.0], [0.0, 60.0, 25.0], [0.0, 0.0, 1.0]])
        a = cv.cameras_from_gsplat(K[None], 64, 48, viewmats=torch.tensor(pose)[None])
        b = cv.cameras_from_gsplat(K, 64, 48, camtoworlds=torch.tensor(np.linalg.inv(pose))[None])
        torch.testing.assert_close(a.w2c, b.w2c, atol=1e-12, rtol=0)
        with pytest.raises(ConfigError, match="exactly one of viewmats"):
            cv.cameras_from_gsplat(K, 64, 48)

    def test_nerfstudio_errors(self) -> None:
        with pytest.raises(ConfigError, match="has no camera_to_worlds"):
            cv.cameras_from_nerfstudio(SimpleNamespace(fx=1))
        cams = nerfstudio_cameras(torch.eye(4, dtype=torch.float64)[None], 70.0, 68.0, 30.5, 25.0, 48, 64)
        bad = SimpleNamespace(**{**vars(cams), "camera_to_worlds": torch.zeros(1, 2, 4)})
        with pytest.raises(ShapeError, match=r"camera_to_worlds of shape \(N, 3, 4\)"):
            cv.cameras_from_nerfstudio(bad)
        bad = SimpleNamespace(**{**vars(cams), "fx": torch.ones(3)})
        with pytest.raises(ShapeError, match="fx with 1 values"):
            cv.cameras_from_nerfstudio(bad)
