"""The shared argument checks of ``v2g._checks``: one map check and one pair check serve the core, ``v2g.eval`` and
the pipeline; each message names the calling function and the caller's argument."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from v2g._checks import check_map, check_pair, split_depth_result
from v2g.errors import ShapeError


class TestCheckMap:
    def test_returns_a_good_map(self) -> None:
        x = torch.zeros(2, 3, 4, 5)
        assert check_map("f", "x", x, 3) is x

    @pytest.mark.parametrize(
        ("shape", "fix"),
        [
            ((2, 4, 5, 3), r"It looks channels-last \(B, H, W, 3\): pass x.permute\(0, 3, 1, 2\)\."),
            ((3, 4, 5), r"It has no batch axis: pass x.unsqueeze\(0\)\."),
            ((2, 2, 4, 5), r"\.$"),
        ],
    )
    def test_messages_name_the_function_argument_and_fix(self, shape: tuple[int, ...], fix: str) -> None:
        with pytest.raises(
            ShapeError, match=r"^f: expected images of shape \(B, 3, H, W\), got .*" + fix
        ) as e:
            check_map("f", "images", torch.zeros(shape), 3)
        assert e.value.expected == "(B, 3, H, W)" and e.value.actual == shape

    def test_batch_label_and_hint(self) -> None:
        with pytest.raises(
            ShapeError, match=r"g: expected depth of shape \(V, 1, H, W\), got \(2, 4, 5\)\. It has no"
        ):
            check_map("g", "depth", torch.zeros(2, 4, 5), 1, batch="V")
        with pytest.raises(ShapeError, match=r"got \(2, 2, 4, 5\)\. Depth is z\.$"):
            check_map("g", "depth", torch.zeros(2, 2, 4, 5), 1, hint=" Depth is z.")
        with pytest.raises(ShapeError, match="g: expected depth to be a torch.Tensor, got list"):
            check_map("g", "depth", [1.0], 1)


class TestCheckPair:
    def test_returns_a_good_pair(self) -> None:
        a, b = torch.zeros(2, 3, 4, 5), torch.ones(2, 3, 4, 5)
        assert check_pair("f", a, b) == (a, b)
        flows = torch.zeros(1, 2, 4, 5)
        assert check_pair("f", flows, flows, channels=2)[0] is flows

    def test_shape_mismatch_shows_both_shapes(self) -> None:
        with pytest.raises(
            ShapeError,
            match=r"^psnr: expected pred and target of the same shape \(B, 3, H, W\), got \(1, 3, 8, 8\) "
            r"and \(1, 3, 8, 9\)\.$",
        ) as e:
            check_pair("psnr", torch.zeros(1, 3, 8, 8), torch.zeros(1, 3, 8, 9))
        assert e.value.actual == ((1, 3, 8, 8), (1, 3, 8, 9))

    def test_wrong_channels_and_the_fix_of_the_wrong_one(self) -> None:
        with pytest.raises(
            ShapeError, match=r"psnr: expected pred and target .* got \(1, 1, 8, 8\) and \(1, 1, 8, 8\)"
        ):
            check_pair("psnr", torch.zeros(1, 1, 8, 8), torch.zeros(1, 1, 8, 8))
        names = ("images_a", "images_b")
        with pytest.raises(
            ShapeError,
            match=r"images_b looks channels-last \(B, H, W, 3\): pass images_b.permute\(0, 3, 1, 2\)\.",
        ):
            check_pair("DISTeacher", torch.zeros(1, 3, 8, 8), torch.zeros(1, 8, 8, 3), names=names)
        with pytest.raises(ShapeError, match=r"T, 3, H, W.*images_a has no batch axis"):
            check_pair("f", torch.zeros(3, 8, 8), torch.zeros(1, 3, 8, 8), names=names, batch="T")

    def test_non_tensors_name_the_argument(self) -> None:
        with pytest.raises(ShapeError, match="l1: expected target to be a torch.Tensor, got ndarray"):
            check_pair("l1", torch.zeros(1, 3, 2, 2), np.zeros((1, 3, 2, 2)))


class TestSplitDepthResult:
    """The one reading of a ``render_depth`` return value (the regularizer's and the drift guard's)."""

    def test_forms(self) -> None:
        d, a = torch.ones(1, 1, 2, 2), torch.zeros(1, 1, 2, 2)
        assert split_depth_result("f", "render_depth", d) == (d, None)
        assert split_depth_result("f", "render_depth", (d, a)) == (d, a)
        assert split_depth_result("f", "render_depth", [d]) == (d, None)
        assert split_depth_result("f", "render_depth", None) == (None, None)
        assert split_depth_result("f", "render_depth", (None, a)) == (None, a)

    @pytest.mark.parametrize(
        ("result", "got"),
        [("depth", "str"), ((), "tuple of length 0"), ([1, 2, 3], "list of length 3"), ({"d": 1}, "dict")],
    )
    def test_other_values_are_errors(self, result: object, got: str) -> None:
        with pytest.raises(
            ShapeError, match=rf"^g: render_depth must return depth or \(depth, alpha\), got {got}\.$"
        ):
            split_depth_result("g", "render_depth", result)

    def test_no_depth_when_one_is_required(self) -> None:
        for result in (None, (None, torch.zeros(1, 1, 2, 2))):
            with pytest.raises(
                ShapeError, match=r"g: fn must return depth or \(depth, alpha\), got no depth"
            ):
                split_depth_result("g", "fn", result, allow_none=False)
