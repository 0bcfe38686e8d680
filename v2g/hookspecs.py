"""Hook specifications of project ``v2g`` (pluggy). Call every hook with keyword arguments only.

A host announces its lifecycle points (``v2g_clip_restored``, ``v2g_pseudo_views_reset``, ``v2g_before_backward``);
V2G (a registered :class:`v2g.V2GRegularizer`) answers them. Replaceable pieces are first-result hooks.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import pluggy

if TYPE_CHECKING:
    import torch

    from v2g.cameras import Cameras

__all__ = ["hookimpl", "hookspec"]

PROJECT_NAME = "v2g"
hookspec = pluggy.HookspecMarker(PROJECT_NAME)
hookimpl = pluggy.HookimplMarker(PROJECT_NAME)


# -------------------------------------------------------------------------------------------------------------------
# lifecycle points announced by the host
# -------------------------------------------------------------------------------------------------------------------
@hookspec
def v2g_clip_restored(frames: torch.Tensor, cameras: Cameras, clip_id: str) -> None:
    """The host restored one clip and will use its frames as pseudo-views.

    :param frames: (T, 3, H, W) restored frames in [0, 1], in trajectory order.
    :param cameras: the T cameras of the frames (K at H x W, OpenCV world-to-camera).
    :param clip_id: identifier of the clip; pairs are never drawn across clips.

    .. versionadded:: 0.1.0
    """


@hookspec
def v2g_pseudo_views_reset() -> None:
    """The host dropped its pseudo-views (a new restoration round begins).

    .. versionadded:: 0.1.0
    """


@hookspec
def v2g_before_backward(base_loss: torch.Tensor, render_depth: Any) -> torch.Tensor | None:
    """The host is about to call ``backward()`` on its loss; return a loss term to add (or None).

    :param base_loss: scalar base reconstruction loss of this step (used for the 0.9 cap, detached).
    :param render_depth: callable ``(cameras, requires_grad) -> (depth (B,1,H,W), alpha (B,1,H,W) or None)``.
    :return: a scalar tensor; the host adds the sum of all results to its loss.

    .. versionadded:: 0.1.0
    """


# -------------------------------------------------------------------------------------------------------------------
# replaceable pieces (first result wins)
# -------------------------------------------------------------------------------------------------------------------
@hookspec(firstresult=True)
def v2g_teacher_flow(
    images_a: torch.Tensor,
    images_b: torch.Tensor,
    clip_id: str,
    index_a: list[int],
    index_b: list[int],
    cameras_a: Cameras,
    cameras_b: Cameras,
) -> torch.Tensor | None:
    """Teacher flow for image pairs of one clip, replacing the configured teacher.

    An implementation may take any subset of the arguments (pluggy passes only those it names), so one written for
    0.1.0 with ``images_a, images_b`` keeps working.

    :param images_a: (B, 3, H, W) in [0, 1].
    :param images_b: (B, 3, H, W) in [0, 1].
    :param clip_id: the clip the frames belong to (as given to ``add_clip``).
    :param index_a: the B frame indices of ``images_a`` in the clip.
    :param index_b: the B frame indices of ``images_b``.
    :param cameras_a: the B cameras of ``images_a`` (as the host gave them).
    :param cameras_b: the B cameras of ``images_b``.
    :return: (B, 2, H, W) forward flow in pixels. Stops at the first non-None result.

    .. versionadded:: 0.1.0
    .. versionchanged:: 0.2.0 ``clip_id``, ``index_a``, ``index_b``, ``cameras_a`` and ``cameras_b``.
    """


@hookspec(firstresult=True)
def v2g_select_pair(
    candidates: list[tuple[str, int, int]], generator: torch.Generator, step: int
) -> tuple[str, int, int] | None:
    """Choose this step's frame pair among the candidates ``(clip_id, i, j)`` (flow i -> j).

    :param candidates: all drawable directed pairs (within one clip, allowed strides, non-zero baseline).
    :param generator: the regularizer's CPU generator (use it so resumed runs stay reproducible).
    :param step: index of the current step.
    :return: one element of ``candidates``. Stops at the first non-None result.

    .. versionadded:: 0.1.0
    """


@hookspec(firstresult=True)
def v2g_render_depth(cameras: Cameras, requires_grad: bool) -> Any:
    """Depth source when ``step()`` is called without ``render_depth``.

    :param cameras: cameras to render (batch of one).
    :param requires_grad: whether the depth must carry gradients (source view) or not (target view).
    :return: ``(depth (B,1,H,W), alpha (B,1,H,W) or None)``. Stops at the first non-None result.

    .. versionadded:: 0.1.0
    """


# -------------------------------------------------------------------------------------------------------------------
# discovery and reporting
# -------------------------------------------------------------------------------------------------------------------
@hookspec
def v2g_adapter_info() -> dict[str, str] | None:
    """Describe a host adapter published in the ``v2g`` entry-point group.

    :return: ``{"name": ..., "host": ..., "install": "module:function", "docs": ...}``; collected from every plugin.

    .. versionadded:: 0.1.0
    """


@hookspec
def v2g_after_step(info: dict[str, Any]) -> None:
    """Called after every ``step()`` / ``loss_from_depths()`` with its info record (for logging).

    .. versionadded:: 0.1.0
    """
