"""The restorer interface: rendered clip (+ depths, cameras, real endpoint references) in, restored clip out.

A restorer stands where the paper's G2V video-diffusion model stands in the co-refinement loop (paper section
3.2, 3.3): the pipeline renders a clip along a trajectory from the current Gaussians, hands it to a restorer,
and uses the restored frames as pseudo-views (photometric loss) and as the V2G teacher's input (optical flow
between restored frames). **V2G's information comes from the restorer**: a restorer whose output is a function
of the current renders and the current depth (``none``; ``classical``, which warps the references with the
rendered depth) yields teacher flow that mostly agrees with the current geometry, so V2G can add only what the
restorer knows beyond the model.

Convention:
    - ``frames`` (T, 3, H, W) float RGB in [0, 1]; ``depths`` (T, 1, H, W) camera z-depth, ``<= 0`` = empty;
      ``alphas`` (T, 1, H, W) in [0, 1].
    - ``cameras``: T cameras, a ``v2g.Cameras`` or anything with ``.K`` (T, 3, 3) px (pixel centres at j +
      0.5) and ``.w2c`` (T, 4, 4) world-to-camera OpenCV; see
      :func:`v2g.reference_pipelines.data.cameras.camera_tensors`.
    - ``references``: frame index -> real image (3, H, W) captured at ``cameras[index]`` (GSFixer-style clips
      have real views at frames 0 and T - 1). May be empty.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

from torch import Tensor

from v2g.errors import ShapeError

from ..data.cameras import camera_tensors

__all__ = ["ClipToRestore", "RestoredClip", "Restorer"]


@dataclass
class ClipToRestore:
    """One rendered clip, as the pipeline hands it to a restorer.

    Attributes:
        frames: (T, 3, H, W) rendered RGB in [0, 1].
        depths: (T, 1, H, W) rendered camera z-depth (expected depth), 0 = empty.
        alphas: (T, 1, H, W) rendered accumulated opacity in [0, 1].
        cameras: the T cameras the frames were rendered at (``v2g.Cameras`` or a ``(K, w2c)`` pair).
        references: frame index -> real image (3, H, W) in [0, 1] taken at that frame's camera. May be empty.
        reference_depths: frame index -> (1, H, W) depth at the reference camera to use for visibility tests
            instead of ``depths[index]`` (e.g. ground-truth depth when a dataset has it). Optional.
        clip_id: a stable name of the clip (e.g. ``"r0c1"``: round 0, clip 1); seeds ``degrade`` and names
            outputs.
        metadata: free-form information that travels with the clip (round, trajectory kind, ...).
    """

    frames: Tensor
    depths: Tensor
    alphas: Tensor
    cameras: Any
    references: dict[int, Tensor] = field(default_factory=dict)
    reference_depths: dict[int, Tensor] = field(default_factory=dict)
    clip_id: str = "clip"
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        f = self.frames
        if f.ndim != 4 or f.shape[1] != 3:
            raise ShapeError(f"ClipToRestore: expected frames of shape (T, 3, H, W), got {tuple(f.shape)}.")
        T, _, H, W = f.shape
        for name in ("depths", "alphas"):
            x = getattr(self, name)
            if tuple(x.shape) != (T, 1, H, W):
                raise ShapeError(
                    f"ClipToRestore: expected {name} of shape {(T, 1, H, W)} to match frames, "
                    f"got {tuple(x.shape)}."
                )
        K, _w2c = camera_tensors(self.cameras)
        if K.shape[0] != T:
            raise ShapeError(f"ClipToRestore: expected {T} cameras to match frames, got {K.shape[0]}.")
        for i, ref in self.references.items():
            if not 0 <= int(i) < T:
                raise ShapeError(f"ClipToRestore: reference frame index {i} is outside the clip [0, {T}).")
            if tuple(ref.shape) != (3, H, W):
                raise ShapeError(
                    f"ClipToRestore: expected references[{i}] of shape {(3, H, W)}, got {tuple(ref.shape)}."
                )
        for i, d in self.reference_depths.items():
            if tuple(d.shape) != (1, H, W):
                raise ShapeError(
                    f"ClipToRestore: expected reference_depths[{i}] of shape {(1, H, W)}, "
                    f"got {tuple(d.shape)}."
                )

    @property
    def num_frames(self) -> int:
        """T, the number of frames."""
        return int(self.frames.shape[0])

    @property
    def height(self) -> int:
        return int(self.frames.shape[2])

    @property
    def width(self) -> int:
        return int(self.frames.shape[3])

    @property
    def K(self) -> Tensor:
        """(T, 3, 3) intrinsics in pixels."""
        return camera_tensors(self.cameras)[0]

    @property
    def w2c(self) -> Tensor:
        """(T, 4, 4) world-to-camera."""
        return camera_tensors(self.cameras)[1]


@runtime_checkable
class Restorer(Protocol):
    """Turns a rendered clip into a restored clip.

    Attributes:
        name: the registry name (``"none"``, ``"classical"``, ``"oracle"``, ``"g2v"``, ...); goes into every
            :class:`RestoredClip`'s metadata, so figures can say which restorer produced them.
    """

    name: str

    def restore(self, clip: ClipToRestore) -> Tensor:
        """Return the restored frames (T, 3, H, W) in [0, 1], on ``clip.frames``' device and dtype."""
        ...


@dataclass
class RestoredClip:
    """A restorer's output with the labels that must travel with it.

    Attributes:
        frames: (T, 3, H, W) restored RGB in [0, 1] (after ``degrade`` when asked for).
        cameras: the cameras the frames are supervised at (the clip's cameras, resized to the frames when the
            restorer works at a larger resolution; pose drift, when simulated, is in the pixels, not here).
        clip_id: the clip's id.
        metadata: at least ``restorer`` (its name), ``oracle`` (True when the frames come from a ground-truth
            oracle: any figure built on them must say so), ``degrade`` (level and families, or None).
        depth: (T, 1, H, W) the depth that came with the frames: the restorer's own (``restore_with_depth``,
            e.g. the oracle's truth) or else the clip's rendered depth; simulated surface artefacts stick
            to it.
        true_depth: True when ``depth`` is an oracle's ground truth.
    """

    frames: Tensor
    cameras: Any
    clip_id: str
    metadata: dict[str, Any] = field(default_factory=dict)
    depth: Tensor | None = None
    true_depth: bool = False
