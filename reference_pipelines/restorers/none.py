"""The ``none`` restorer: the rendered frames as they are (pseudo-views = renders; a control, not a method).

V2G's teacher flow on renders of the current Gaussians agrees with the current geometry by construction, so
V2G can add nothing with it: use it to check that a gain comes from the restorer, not from the term itself.
"""

from __future__ import annotations

from torch import Tensor

from .protocol import ClipToRestore

__all__ = ["NoneRestorer"]


class NoneRestorer:
    """Returns ``clip.frames`` clamped to [0, 1]."""

    name = "none"

    def restore(self, clip: ClipToRestore) -> Tensor:
        return clip.frames.clamp(0.0, 1.0)
