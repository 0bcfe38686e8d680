"""The standard 3DGS ``point_cloud.ply`` (the layout of graphdeco's trainer, which SuperSplat, the graphdeco SIBR
viewer, gsplat's exporters and most web viewers read).

One binary little-endian ``vertex`` element, float32 properties in this order::

    x y z  nx ny nz  f_dc_0 f_dc_1 f_dc_2  f_rest_0 .. f_rest_{3(K-1)-1}  opacity  scale_0 scale_1 scale_2
    rot_0 rot_1 rot_2 rot_3

- normals are zeros (graphdeco writes zeros too);
- ``f_dc_c`` is the DC SH coefficient of channel c; ``f_rest`` is channel-major: the K-1 higher coefficients of R,
  then of G, then of B (graphdeco's ``features_rest.transpose(1, 2).flatten(1)``);
- ``opacity`` is the logit (viewers apply the sigmoid), ``scale_*`` the log standard deviations (viewers apply
  ``exp``), ``rot_*`` the quaternion w, x, y, z (viewers normalise).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

from v2g.errors import ShapeError

from .checkpoint import atomic_write_bytes
from .gaussians import GaussianModel

__all__ = ["ply_property_names", "read_ply", "write_ply"]


def ply_property_names(sh_degree: int) -> list[str]:
    """The vertex property names, in file order, for SH degree ``sh_degree``."""
    n_rest = 3 * ((sh_degree + 1) ** 2 - 1)
    return [
        "x",
        "y",
        "z",
        "nx",
        "ny",
        "nz",
        "f_dc_0",
        "f_dc_1",
        "f_dc_2",
        *(f"f_rest_{i}" for i in range(n_rest)),
        "opacity",
        "scale_0",
        "scale_1",
        "scale_2",
        "rot_0",
        "rot_1",
        "rot_2",
        "rot_3",
    ]


def write_ply(path: str | Path, model: GaussianModel) -> None:
    """Write ``model`` as a standard 3DGS PLY, atomically (temp file + ``os.replace``)."""
    p = {k: v.detach().float().cpu() for k, v in model.params.items()}
    n = len(model)
    rest = p["shN"].transpose(1, 2).reshape(n, -1)  # (N, 3 * (K - 1)), channel-major
    columns = torch.cat(
        [
            p["means"],
            torch.zeros(n, 3),
            p["sh0"].reshape(n, 3),
            rest,
            p["opacities"][:, None],
            p["scales"],
            p["quats"],
        ],
        dim=1,
    ).numpy()
    names = ply_property_names(model.sh_degree)
    header = (
        "\n".join(
            [
                "ply",
                "format binary_little_endian 1.0",
                f"element vertex {n}",
                *(f"property float {k}" for k in names),
                "end_header",
            ]
        )
        + "\n"
    )
    data = np.ascontiguousarray(columns, dtype="<f4")
    atomic_write_bytes(Path(path), header.encode("ascii") + data.tobytes())


def read_ply(path: str | Path) -> GaussianModel:
    """Read a 3DGS PLY written by :func:`write_ply` or graphdeco's trainer (binary little-endian, float32).

    Raises:
        ShapeError: the file is not a binary little-endian 3DGS vertex PLY (the message names what is missing).
    """
    raw = Path(path).read_bytes()
    end = raw.find(b"end_header\n")
    if not raw.startswith(b"ply\n") or end < 0:
        raise ShapeError(f"read_ply: {path} is not a PLY file (no 'ply' magic or 'end_header').")
    lines = raw[:end].decode("ascii").splitlines()
    if "format binary_little_endian 1.0" not in lines:
        raise ShapeError(f"read_ply: {path}: expected 'format binary_little_endian 1.0'.")
    count = next((int(ln.split()[2]) for ln in lines if ln.startswith("element vertex")), None)
    names = [ln.split()[2] for ln in lines if ln.startswith("property ")]
    if count is None or any(ln.split()[1] != "float" for ln in lines if ln.startswith("property ")):
        raise ShapeError(f"read_ply: {path}: expected one 'element vertex' with float properties.")
    n_rest = sum(1 for k in names if k.startswith("f_rest_"))
    sh_degree = round(math.sqrt(n_rest / 3 + 1)) - 1
    if names != ply_property_names(sh_degree):
        raise ShapeError(
            f"read_ply: {path}: the properties are not the 3DGS layout; expected {ply_property_names(sh_degree)}, got "
            f"{names}.",
            expected=ply_property_names(sh_degree),
            actual=names,
        )
    body = raw[end + len(b"end_header\n") :]
    values = np.frombuffer(body, dtype="<f4", count=count * len(names)).reshape(count, len(names))
    cols = {k: i for i, k in enumerate(names)}
    t = torch.from_numpy(values.copy())

    def take(*keys: str) -> torch.Tensor:
        return t[:, [cols[k] for k in keys]]

    k_rest = (sh_degree + 1) ** 2 - 1
    params = {
        "means": take("x", "y", "z"),
        "sh0": take("f_dc_0", "f_dc_1", "f_dc_2").reshape(count, 1, 3),
        "shN": take(*(f"f_rest_{i}" for i in range(3 * k_rest))).reshape(count, 3, k_rest).transpose(1, 2),
        "opacities": take("opacity")[:, 0],
        "scales": take("scale_0", "scale_1", "scale_2"),
        "quats": take("rot_0", "rot_1", "rot_2", "rot_3"),
    }
    return GaussianModel(params, sh_degree=sh_degree)
