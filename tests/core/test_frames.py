"""Restored-frame validation: every refused case names the source, the frame index and the fix."""

from __future__ import annotations

import pytest
import torch

from tests.core.conftest import look_cameras
from v2g.errors import InputError, ShapeError
from v2g.frames import check_restored_frames

SRC = "restorer 'oracle'"


def _frames(t: int = 4, h: int = 12, w: int = 16) -> torch.Tensor:
    return torch.rand(t, 3, h, w, generator=torch.Generator().manual_seed(0))


def test_good_frames_pass_and_come_back_unchanged() -> None:
    frames = _frames()
    assert check_restored_frames(frames, source=SRC, cameras=look_cameras(4)) is frames
    # the tolerance admits small codec overshoot
    assert check_restored_frames(frames * 1.0005, source=SRC) is not None


def test_uint8_frames_name_the_division() -> None:
    with pytest.raises(ShapeError, match=r"restorer 'oracle'.*uint8.*divide by 255"):
        check_restored_frames((_frames() * 255).to(torch.uint8), source=SRC)


def test_float_frames_in_0_255_name_frame_and_fix() -> None:
    frames = _frames()
    frames[2] *= 255
    with pytest.raises(InputError, match=r"restorer 'oracle'.*frame 2.*0\.\.255: divide by 255"):
        check_restored_frames(frames, source=SRC)


def test_minus_one_one_frames_are_recognised() -> None:
    with pytest.raises(InputError, match=r"frame 0.*\[-1, 1\]"):
        check_restored_frames(_frames() * 2 - 1, source=SRC)


def test_nan_frame_names_its_index() -> None:
    frames = _frames()
    frames[3, 1, 2, 2] = float("nan")
    with pytest.raises(InputError, match=r"restorer 'oracle'.*frame 3.*NaN"):
        check_restored_frames(frames, source=SRC)


def test_constant_frame_is_refused() -> None:
    frames = _frames()
    frames[1] = 0.5
    with pytest.raises(InputError, match=r"frame 1 is constant"):
        check_restored_frames(frames, source=SRC)


def test_shape_and_camera_mismatches() -> None:
    with pytest.raises(ShapeError, match=r"channels-last"):
        check_restored_frames(_frames().permute(0, 2, 3, 1), source=SRC)
    with pytest.raises(ShapeError, match=r"4 frames but 5 cameras"):
        check_restored_frames(_frames(), source=SRC, cameras=look_cameras(5))
    with pytest.raises(ShapeError, match=r"cameras.resize\(12, 16\)"):
        check_restored_frames(_frames(), source=SRC, cameras=look_cameras(4, 24, 32))
    with pytest.raises(ShapeError, match=r"at least 2"):
        check_restored_frames(_frames(1), source=SRC, min_frames=2)


def test_depth_is_finite_where_valid() -> None:
    frames = _frames()
    depth = torch.rand(4, 1, 12, 16) + 1.0
    depth[2, 0, 3, 3] = float("nan")
    with pytest.raises(InputError, match=r"frame 2 has NaN or inf depth"):
        check_restored_frames(frames, source=SRC, depth=depth)
    valid = torch.isfinite(depth)
    assert check_restored_frames(frames, source=SRC, depth=depth, depth_valid=valid) is frames
    with pytest.raises(ShapeError, match=r"integer depth"):
        check_restored_frames(frames, source=SRC, depth=(depth.nan_to_num() * 1000).to(torch.int32))
    with pytest.raises(ShapeError, match=r"\(4, 1, 12, 16\)"):
        check_restored_frames(frames, source=SRC, depth=depth[:, :, :6])
