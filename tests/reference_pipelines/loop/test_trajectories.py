"""Trajectories (appendix A.3): known answers on cameras placed on circles and ellipses."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from v2g.reference_pipelines.loop.trajectories import (
    camera_up,
    ellipse_trajectory,
    gsfixer_clips,
    look_at,
    optical_axes_center,
    orbit_frame,
    pca_circle_trajectory,
)

from v2g.errors import ConfigError, ShapeError

UP = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)


def ring(n=8, a=3.0, b=3.0, h=1.0, target=(0.0, 0.0, 0.0), arc=2 * math.pi, offset=0.0):
    th = offset + arc * torch.arange(n, dtype=torch.float64) / (n if arc >= 2 * math.pi else n - 1)
    eye = torch.stack([a * torch.cos(th), b * torch.sin(th), torch.full_like(th, h)], 1) + torch.tensor(
        target, dtype=torch.float64
    )
    w2c = look_at(eye, torch.tensor(target, dtype=torch.float64), UP)
    K = torch.tensor([[100.0, 0, 32], [0, 100, 24], [0, 0, 1]], dtype=torch.float64).repeat(n, 1, 1)
    return K, w2c


def centres(w2c):
    return -(w2c[:, :3, :3].transpose(1, 2) @ w2c[:, :3, 3:])[..., 0]


def assert_rigid(w2c):
    R = w2c[:, :3, :3]
    torch.testing.assert_close(
        R @ R.transpose(1, 2), torch.eye(3, dtype=R.dtype).expand_as(R), atol=1e-9, rtol=0
    )
    assert torch.allclose(torch.linalg.det(R), torch.ones(len(R), dtype=R.dtype), atol=1e-9)
    torch.testing.assert_close(w2c[:, 3], torch.tensor([0, 0, 0, 1.0], dtype=w2c.dtype).expand(len(w2c), 4))


def test_look_at_known_answer():
    w2c = look_at(torch.tensor([[0.0, -5.0, 0.0]]), torch.zeros(3), UP)[0]
    # Looking along +y with z up: x_cam = +x_world, y_cam = -z_world, z_cam = +y_world.
    torch.testing.assert_close(
        w2c[:3, :3], torch.tensor([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]], dtype=torch.float64)
    )
    torch.testing.assert_close(w2c[:3, 3], torch.tensor([0.0, 0, 5], dtype=torch.float64))
    with pytest.raises(ConfigError, match="looks along its up vector"):
        look_at(torch.tensor([[0.0, 0, 5]]), torch.zeros(3), UP)


def test_circle_center_and_radii():
    _K, w2c = ring(n=7, a=3.0, b=3.0, h=1.2, target=(0.5, -0.2, 0.3))
    c = optical_axes_center(w2c)
    torch.testing.assert_close(c, torch.tensor([0.5, -0.2, 0.3], dtype=torch.float64), atol=1e-9, rtol=0)
    torch.testing.assert_close(camera_up(w2c) @ UP, torch.tensor(1.0, dtype=torch.float64), atol=0.1, rtol=0)
    fr = orbit_frame(w2c, up=UP)
    torch.testing.assert_close(fr["radii"], torch.tensor([3.0, 3.0], dtype=torch.float64), atol=1e-9, rtol=0)
    assert abs(float(fr["height"]) - 1.2) < 1e-9  # eyes at target + (.., .., h)


def test_ellipse_radii_and_path():
    K, w2c = ring(n=12, a=4.0, b=2.0, h=1.0)
    fr = orbit_frame(w2c, up=UP)
    torch.testing.assert_close(fr["radii"], torch.tensor([4.0, 2.0], dtype=torch.float64), atol=1e-9, rtol=0)
    traj = ellipse_trajectory(K, w2c, 24, up=UP, height_variation=0.0)
    assert len(traj) == 24 and traj.K.shape == (24, 3, 3) and traj.kind == "ellipse"
    assert_rigid(traj.w2c)
    o = centres(traj.w2c)
    torch.testing.assert_close((o[:, 0] / 4) ** 2 + (o[:, 1] / 2) ** 2, torch.ones(24, dtype=torch.float64))
    torch.testing.assert_close(o[:, 2], torch.ones(24, dtype=torch.float64))
    torch.testing.assert_close(o[0], centres(w2c)[0], atol=1e-9, rtol=0)  # starts at the first camera's angle
    # Every frame looks at the centre: the optical axis passes through the origin.
    axis = traj.w2c[:, 2, :3]
    torch.testing.assert_close(
        torch.linalg.cross(axis, -o).norm(dim=1), torch.zeros(24, dtype=torch.float64), atol=1e-9, rtol=0
    )
    # Image x stays horizontal (consistent up): the camera x axis has no up component.
    assert float(traj.w2c[:, 0, 2].abs().max()) < 1e-9


def test_height_variation_shrinks_and_alternates():
    K, w2c = ring(n=6, a=3.0, b=3.0, h=1.0)
    amps = []
    for r in range(4):
        o = centres(ellipse_trajectory(K, w2c, 40, round_index=r, height_variation=0.1, up=UP).w2c)
        dev = o[:, 2] - 1.0
        amps.append(float(dev[10]))  # theta = theta0 + pi/2: sin = 1 (theta0 = 0 here)
    assert amps[0] == pytest.approx(0.3, abs=1e-9)  # 0.1 * mean radius 3
    assert [math.copysign(1, a) for a in amps] == [1, -1, 1, -1]
    assert all(abs(amps[k + 1]) == pytest.approx(abs(amps[k]) / 2) for k in range(3))


def test_pca_circle_full_loop_and_phase():
    K, w2c = ring(n=8, a=2.5, b=2.5, h=0.7)
    t0 = pca_circle_trajectory(K, w2c, 16, round_index=0)
    t1 = pca_circle_trajectory(K, w2c, 16, round_index=1)
    for t in (t0, t1):
        assert_rigid(t.w2c)
        o = centres(t.w2c)
        torch.testing.assert_close(o[:, :2].norm(dim=1), torch.full((16,), 2.5, dtype=torch.float64))
        torch.testing.assert_close(o[:, 2], torch.full((16,), 0.7, dtype=torch.float64))
    a0 = torch.atan2(centres(t0.w2c)[0, 1], centres(t0.w2c)[0, 0])
    a1 = torch.atan2(centres(t1.w2c)[0, 1], centres(t1.w2c)[0, 0])
    assert abs(float(torch.remainder(a1 - a0, 2 * math.pi)) - 2 * math.pi * 0.6180339887) < 1e-6


def test_pca_circle_stays_within_partial_coverage():
    K, w2c = ring(n=5, a=3.0, b=3.0, h=1.0, arc=math.radians(120), offset=math.radians(-60))
    for r in range(3):
        o = centres(pca_circle_trajectory(K, w2c, 30, round_index=r).w2c)
        # The PCA circle is centred at the mean of the centres; its frames stay within the cameras' angle
        # range
        # seen from that centre.
        m = centres(w2c).mean(0)
        ang = torch.atan2(o[:, 1] - m[1], o[:, 0] - m[0])
        cam = torch.atan2(centres(w2c)[:, 1] - m[1], centres(w2c)[:, 0] - m[0])
        assert float(ang.min()) >= float(cam.min()) - 1e-9 and float(ang.max()) <= float(cam.max()) + 1e-9
        assert float(ang.max() - ang.min()) > math.radians(100)


def test_ellipse_covered_arc_stays_within_the_cameras():
    K, w2c = ring(n=5, a=3.0, b=3.0, h=1.0, arc=math.radians(120), offset=math.radians(-60))
    cam = torch.atan2(centres(w2c)[:, 1], centres(w2c)[:, 0])
    for r in range(3):
        o = centres(ellipse_trajectory(K, w2c, 30, round_index=r, arc="covered", up=UP).w2c)
        ang = torch.atan2(o[:, 1], o[:, 0])
        assert float(ang.min()) >= float(cam.min()) - 1e-9 and float(ang.max()) <= float(cam.max()) + 1e-9
        assert float(ang.max() - ang.min()) > math.radians(100)
    with pytest.raises(ConfigError, match="arc 'full' or 'covered'"):
        ellipse_trajectory(K, w2c, arc="half")


def test_gsfixer_clips_endpoints_are_references():
    K, w2c = ring(n=3, a=3.0, b=2.0, h=1.0, arc=math.radians(150), offset=-1.0)
    K = K.clone()
    K[1, 0, 0] = 110.0
    w2c = w2c.clone()
    w2c[1, :3, 3] += torch.tensor([0.1, -0.05, 0.2], dtype=torch.float64)  # off the fitted ellipse
    clips = gsfixer_clips(K, w2c, 13, up=UP)
    assert [c.references for c in clips] == [{0: 0, 12: 1}, {0: 1, 12: 2}]
    for c in clips:
        i, j = c.references[0], c.references[12]
        torch.testing.assert_close(c.w2c[0], w2c[i], atol=0, rtol=0)
        torch.testing.assert_close(c.w2c[-1], w2c[j], atol=0, rtol=0)
        torch.testing.assert_close(c.K[0], K[i]) and torch.testing.assert_close(c.K[-1], K[j])
        assert_rigid(c.w2c)
        steps = (centres(c.w2c)[1:] - centres(c.w2c)[:-1]).norm(dim=1)
        assert float(steps.max()) < 3 * float(steps.mean())  # smooth: no jumps at the blend boundaries
    mid = clips[0].w2c[6]  # the middle frame is on the ellipse, looking at the centre
    fr = orbit_frame(w2c, up=UP)
    o = centres(mid[None])[0] - fr["center"]
    x, y = o @ fr["e1"], o @ fr["e2"]
    a, b = fr["radii"]
    assert float((x / a) ** 2 + (y / b) ** 2) == pytest.approx(1.0, abs=1e-9)


def test_trajectory_errors():
    K, w2c = ring(n=4)
    with pytest.raises(ShapeError, match=r"expected K \(N, 3, 3\)"):
        ellipse_trajectory(K[:, :2], w2c)
    with pytest.raises(ConfigError, match="at least 2 input cameras"):
        pca_circle_trajectory(K[:1], w2c[:1])
    with pytest.raises(ConfigError, match="num_frames >= 2"):
        ellipse_trajectory(K, w2c, 1)
    with pytest.raises(ConfigError, match="height_decay"):
        ellipse_trajectory(K, w2c, height_decay=2.0)
    with pytest.raises(ConfigError, match="blend"):
        gsfixer_clips(K, w2c, blend=0.7)
    with pytest.raises(ConfigError, match=r"pair \(1, 1\)"):
        gsfixer_clips(K, w2c, pairs=[(1, 1)])
    upside_down = w2c[:2].clone()
    upside_down[1, :2] = -upside_down[0, :2]  # camera 0 rolled by 180 degrees: the two up directions cancel
    with pytest.raises(ConfigError, match="cancel out"):
        camera_up(upside_down)
    cams = ellipse_trajectory(K, w2c, 5).cameras(48, 64)
    assert cams.K.dtype == torch.float32 and len(cams) == 5
    assert np.isfinite(cams.w2c.numpy()).all()
