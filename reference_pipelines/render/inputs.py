"""A renderer call's arguments and their validation, shared by every backend (raise, never assert)."""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor

from v2g.errors import ConfigError, DeviceError, ShapeError

__all__ = ["RenderCall", "check_render_inputs"]


@dataclass(frozen=True)
class RenderCall:
    """The arguments of one :class:`Renderer` call, as backends receive them (see ``Renderer.__call__``)."""

    means: Tensor
    quats: Tensor
    scales: Tensor
    opacities: Tensor
    colors: Tensor
    viewmats: Tensor
    Ks: Tensor
    width: int
    height: int
    sh_degree: int | None = None
    backgrounds: Tensor | None = None
    near_plane: float = 0.01
    far_plane: float = 1e10

    @property
    def n_gaussians(self) -> int:
        """N."""
        return int(self.means.shape[0])

    @property
    def n_cameras(self) -> int:
        """C."""
        return int(self.viewmats.shape[0])


def _shape(name: str, x: object, expected: tuple[int | str, ...], fn: str) -> None:
    if not isinstance(x, Tensor):
        raise ShapeError(f"{fn}: expected {name} to be a torch.Tensor, got {type(x).__name__}.")
    want = "(" + ", ".join(str(e) for e in expected) + ")"
    if x.ndim != len(expected) or any(isinstance(e, int) and s != e for s, e in zip(x.shape, expected)):
        raise ShapeError(
            f"{fn}: expected {name} of shape {want}, got {tuple(x.shape)}.",
            expected=want,
            actual=tuple(x.shape),
        )
    if not x.is_floating_point():
        raise ShapeError(
            f"{fn}: expected {name} to be floating point, got {x.dtype}.", expected="float", actual=x.dtype
        )


def check_render_inputs(fn: str, call: RenderCall) -> tuple[int, int]:
    """Check the arguments of a :class:`~v2g.reference_pipelines.render.Renderer` call.

    Args:
        fn: the caller's name, used in messages.
        call: the call's arguments.

    Returns:
        ``(N, C)``: the number of Gaussians and of cameras.

    Raises:
        ShapeError: a tensor has the wrong shape or a non-float dtype.
        ConfigError: width, height, sh_degree or the clipping planes are out of range.
        DeviceError: the tensors are not all on one device.
    """
    k = call
    _shape("means", k.means, ("N", 3), fn)
    n = k.means.shape[0]
    _shape("quats", k.quats, (n, 4), fn)
    _shape("scales", k.scales, (n, 3), fn)
    _shape("opacities", k.opacities, (n,), fn)
    _shape("viewmats", k.viewmats, ("C", 4, 4), fn)
    c = k.viewmats.shape[0]
    _shape("Ks", k.Ks, (c, 3, 3), fn)
    for name, v in (("width", k.width), ("height", k.height)):
        if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
            raise ConfigError(
                f"{fn}: expected {name} to be a positive int, got {v!r}.", expected="int > 0", actual=v
            )
    if k.sh_degree is None:
        if not isinstance(k.colors, Tensor) or k.colors.ndim != 2:
            got = tuple(k.colors.shape) if isinstance(k.colors, Tensor) else type(k.colors).__name__
            raise ShapeError(
                f"{fn}: expected colors of shape (N, 3) when sh_degree is None, got {got}; "
                "pass sh_degree for SH coefficients (N, K, 3).",
                expected="(N, 3)",
                actual=got,
            )
        _shape("colors", k.colors, (n, 3), fn)
    else:
        deg = k.sh_degree
        if not isinstance(deg, int) or isinstance(deg, bool) or not 0 <= deg <= 3:
            raise ConfigError(
                f"{fn}: expected sh_degree in 0..3 or None, got {deg!r}.", expected="0..3", actual=deg
            )
        _shape("colors", k.colors, (n, "K", 3), fn)
        need = (deg + 1) ** 2
        if k.colors.shape[1] < need:
            raise ShapeError(
                f"{fn}: sh_degree {deg} needs colors with K >= {need} coefficients, got K = {k.colors.shape[1]}.",
                expected=need,
                actual=k.colors.shape[1],
            )
    if k.backgrounds is not None:
        _shape("backgrounds", k.backgrounds, (c, 3), fn)
    if not (0.0 <= k.near_plane < k.far_plane):
        raise ConfigError(
            f"{fn}: expected 0 <= near_plane < far_plane, got near_plane={k.near_plane}, far_plane={k.far_plane}.",
            expected="0 <= near < far",
            actual=(k.near_plane, k.far_plane),
        )
    tensors = {"means": k.means, "quats": k.quats, "scales": k.scales, "opacities": k.opacities,
               "colors": k.colors, "viewmats": k.viewmats, "Ks": k.Ks, "backgrounds": k.backgrounds}  # fmt: skip
    devices = {name: v.device for name, v in tensors.items() if v is not None}
    if len(set(devices.values())) > 1:
        listing = ", ".join(f"{name} on {v}" for name, v in devices.items())
        raise DeviceError(
            f"{fn}: expected all tensors on one device, got {listing}; move them with .to(device)."
        )
    return n, c
