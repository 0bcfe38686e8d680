"""The restorer protocol's clip container: shape checks and camera unpacking."""

from __future__ import annotations

import pytest
import torch
from v2g.reference_pipelines.data.cameras import as_cameras, camera_tensors
from v2g.reference_pipelines.restorers.protocol import ClipToRestore

import v2g
from v2g.errors import ShapeError


def _cams(T: int):
    return v2g.Cameras(torch.eye(3).repeat(T, 1, 1), torch.eye(4).repeat(T, 1, 1), 4, 5)


def _clip(**kw):
    T = 3
    args = {
        "frames": torch.zeros(T, 3, 4, 5),
        "depths": torch.ones(T, 1, 4, 5),
        "alphas": torch.ones(T, 1, 4, 5),
        "cameras": _cams(T),
    }
    args.update(kw)
    return ClipToRestore(**args)


def test_clip_properties():
    c = _clip(references={0: torch.zeros(3, 4, 5)}, clip_id="r0c1")
    assert (c.num_frames, c.height, c.width) == (3, 4, 5)
    assert c.K.shape == (3, 3, 3) and c.w2c.shape == (3, 4, 4)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"frames": torch.zeros(3, 4, 4, 5)}, "frames of shape"),
        ({"depths": torch.zeros(3, 4, 5)}, "depths of shape"),
        ({"alphas": torch.zeros(2, 1, 4, 5)}, "alphas of shape"),
        ({"cameras": (torch.eye(3).repeat(2, 1, 1), torch.eye(4).repeat(2, 1, 1))}, "3 cameras"),
        ({"references": {5: torch.zeros(3, 4, 5)}}, "outside the clip"),
        ({"references": {0: torch.zeros(3, 5, 4)}}, r"references\[0\]"),
        ({"reference_depths": {0: torch.zeros(3, 4, 5)}}, r"reference_depths\[0\]"),
    ],
)
def test_clip_errors(kw, match):
    with pytest.raises(ShapeError, match=match):
        _clip(**kw)


def test_camera_helpers():
    K, w2c = torch.eye(3)[None], torch.eye(4)[None]
    cams = v2g.Cameras(K, w2c, 4, 5)
    assert torch.equal(camera_tensors(cams)[0], K) and camera_tensors((K, w2c))[1] is w2c
    assert as_cameras(cams, 4, 5) is cams
    built = as_cameras((K, w2c), 4, 5)
    assert isinstance(built, v2g.Cameras) and (built.height, built.width) == (4, 5)
    with pytest.raises(ShapeError, match="expected a v2g.Cameras"):
        camera_tensors(object())
    with pytest.raises(ShapeError, match="expected tensors"):
        camera_tensors((1, 2))
    with pytest.raises(ShapeError, match=r"K \(B, 3, 3\) and w2c"):
        camera_tensors((torch.eye(3), torch.eye(4)))
    with pytest.raises(ShapeError, match="cameras are for 4x5 images, expected 8x10"):
        as_cameras(cams, 8, 10)
