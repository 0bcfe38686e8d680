"""``v2g check-host <kind> <checkout>``: does the adapter still fit this host checkout (a user's fork, say)?

The command imports the host's real training module with its compiled extensions and missing heavy dependencies
stubbed (:mod:`v2g.adapters.host_import`), installs the adapter with ``install()`` exactly as its guide says, drives
the capture points the way the host calls them with host-shaped data (its own ``CameraInfo``/camera classes, its
frame layouts and sizes), and prints one table:

- each patch point found or missing (with the ``install()`` argument that names it in a fork that moved it);
- per restoration mode: does a clip reach V2G, in frame order, with the host's camera (its own camera class's
  projection, rescaled to the frames as the host resizes) to ``--tol`` px (1e-3);
- static facts that decide whether a mode can run at all (a ``run()`` whose ``add_trainset`` call does not match the
  method's signature is a host bug, reported, not counted as an adapter failure);
- is ``uninstall()`` exact (every wrapped class and module dict entry back, by identity);
- the teacher-cache memory per clip (measured on the regularizer with the host's clip length and frame size) and
  per restoration round.

It exits 1 when a check fails and names what to pass to ``install()``. guidedvd's wrapper methods need DUSt3R and the
video model, so their bodies are replaced during the check by ones returning the host's shapes (``[T, H, W, 3]``
renders and ``camera_traj_c2ws`` ``[T, 4, 4]``; the clip ``[T, 3, h, w]`` in [0, 1]); their signatures are checked
against the real ones and the real methods are put back afterwards. GenFusion's and GSFixer's ``add_trainset`` run
as they are.
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import functools
import importlib
import inspect
import math
import sys
import textwrap
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from v2g.errors import ConfigError

from .base import V2GAdapterWarning
from .host_import import host_modules, import_host_module, is_stub

__all__ = ["HOSTS", "HostKind", "Report", "Row", "check_host", "main"]


@dataclass(frozen=True)
class HostKind:
    """What one host looks like: where its modules are, what is stubbed, its clip shapes.

    Attributes:
        name: ``genfusion``, ``gsfixer`` or ``guidedvd``.
        adapter: the ``v2g.adapters`` module that installs it.
        subdirs: folders tried below the given path (the training module's folder).
        targets: role -> ``"module"`` or ``"module:Attr.attr"`` in the checkout.
        stub: compiled extensions always stubbed.
        clip_length, frame_size, camera_size: one restored clip: frames and the size of the cameras the host gives.
        clips_per_round: clips one restoration round produces (for the memory per round).
    """

    name: str
    adapter: str
    subdirs: tuple[str, ...]
    targets: dict[str, str]
    stub: tuple[str, ...]
    clip_length: int
    frame_size: tuple[int, int]
    camera_size: tuple[int, int]
    clips_per_round: int


_GENFUSION_TARGETS = {
    "train_module": "train",
    "trainer": "train:TrainManager",
    "train_method": "train:TrainManager.train",
    "render": "train:render",
    "outpaint_base": "extrapolation.outpaint.base:OutpaintBase",
    "regset": "datasets.regset:RegSet",
    "camera_info": "utils.camera_utils:CameraInfo",
    "host_camera": "utils.camera_utils:SampleCamera",
}
HOSTS: dict[str, HostKind] = {
    # GenFusion: 16-frame clips at the crop size (960 x 512), K already crop-shifted; 7 clips per sparse round
    "genfusion": HostKind(
        "genfusion",
        "genfusion",
        ("Reconstruction",),
        _GENFUSION_TARGETS,
        ("diff_surfel_rasterization", "simple_knn"),
        16,
        (512, 960),
        (512, 960),
        7,
    ),
    # GSFixer: 49-frame clips at 480 x 720, full-resolution CameraInfo (Mip-NeRF 360 at factor 4); 7 clips per round
    "gsfixer": HostKind(
        "gsfixer",
        "gsfixer",
        ("Reconstruction",),
        {**_GENFUSION_TARGETS, "outpaint_base": "gsfixer.extrapolation.outpaint.base:OutpaintBase"},
        ("diff_gaussian_rasterization", "simple_knn", "fused_ssim"),
        49,
        (480, 720),
        (822, 1237),
        7,
    ),
    # guidedvd: 25-frame clips from the video model at 320 x 512, resized to the training size; 1 clip per round
    "guidedvd": HostKind(
        "guidedvd",
        "viewcrafter",
        (),
        {
            "train_module": "train_guidedvd",
            "training": "train_guidedvd:training",
            "render": "train_guidedvd:render",
            "wrapper_cls": "utils.viewcrafter_wrapper:ViewCrafterWrapper",
            "host_camera": "scene.cameras:PseudoCamera",
            "camera_info": "scene.dataset_readers:CameraInfo",
        },
        ("diff_gaussian_rasterization", "simple_knn"),
        25,
        (320, 512),
        (480, 640),
        1,
    ),
}
HOSTS["viewcrafter"] = HOSTS["guidedvd"]

# the install() argument that names each role, for the hint of a missing point
_HINTS = {
    "train_module": "train_module=<the training module>",
    "trainer": "trainer='<class name>'",
    "train_method": "train_method='<method name>'",
    "render": "render_name='<render function name>'",
    "outpaint_base": "outpaint_base=<the class with add_trainset>",
    "regset": "regset=<the class with clear()>",
    "training": "training='<training function name>'",
    "wrapper_cls": "wrapper_cls=<the ViewCrafterWrapper class>",
    "camera_info": "(a --target camera_info=module:Class for the check)",
    "host_camera": "(a --target host_camera=module:Class for the check)",
}


@dataclass
class Row:
    """One line of the table: ``status`` is ``ok``, ``FAIL`` or ``note`` (a host fact that fails nothing)."""

    check: str
    status: str
    detail: str
    hint: str = ""


@dataclass
class Report:
    """The outcome of :func:`check_host`: the rows, the stubbed modules, whether everything passed."""

    kind: str
    root: str
    rows: list[Row] = field(default_factory=list)
    stubbed: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return all(r.status != "FAIL" for r in self.rows)

    def add(self, check: str, ok: bool | None, detail: str, hint: str = "") -> bool:
        self.rows.append(Row(check, "note" if ok is None else ("ok" if ok else "FAIL"), detail, hint))
        return bool(ok)

    def table(self) -> str:
        """Markdown table of the rows, then the stubbed modules and the install() hints."""
        lines = [
            f"v2g check-host {self.kind} {self.root}",
            "",
            "| check | result | detail |",
            "|---|---|---|",
        ]
        lines += [f"| {r.check} | {r.status} | {r.detail} |" for r in self.rows]
        if self.stubbed:
            lines += ["", "stubbed modules: " + ", ".join(sorted({s.split(".")[0] for s in self.stubbed}))]
        hints = [r.hint for r in self.rows if r.status == "FAIL" and r.hint]
        if hints:
            lines += ["", "pass to install() (or to the check): " + "; ".join(dict.fromkeys(hints))]
        lines += ["", "result: " + ("all checks passed" if self.ok else "FAILED")]
        return "\n".join(lines)


# -- helpers ---------------------------------------------------------------------------------------------------------
def _resolve(state: Any, target: str) -> Any:
    module_name, _, attrs = target.partition(":")
    obj = import_host_module(state, module_name)
    for name in filter(None, attrs.split(".")):
        obj = getattr(obj, name)
    if is_stub(obj):
        raise AttributeError(f"{target} is a stub (its module was not importable)")
    return obj


def _where(obj: Any) -> str:
    try:
        file = Path(inspect.getsourcefile(obj) or "?").name
        return f"{file}:{inspect.getsourcelines(obj)[1]}"
    except (OSError, TypeError):
        return "?"


def _calls(func: Any, attr: str) -> list[tuple[int, int]]:
    """(line, argument count) of every ``<x>.<attr>(...)`` call in ``func``'s source (absolute line numbers)."""
    try:
        lines, start = inspect.getsourcelines(func)
    except (OSError, TypeError):
        return []
    tree = ast.parse(textwrap.dedent("".join(lines)))
    return [
        (start + node.lineno - 1, len(node.args) + len(node.keywords))
        for node in ast.walk(tree)
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == attr
    ]


_ADAPTER_CLASSES = {
    "genfusion": "GenFusionAdapter",
    "gsfixer": "GSFixerAdapter",
    "viewcrafter": "ViewCrafterAdapter",
}


def _start_row(report: Report, func: Any, name: str, adapter_module: Any) -> None:
    """Whether the training function gates its pseudo-view term on ``args.<name>`` (the default start of V2G)."""
    try:
        source = inspect.getsource(func)
    except (OSError, TypeError):
        source = ""
    found = f".{name}" in source
    adapter_cls = getattr(adapter_module, _ADAPTER_CLASSES[adapter_module.__name__.rpartition(".")[2]])
    default = adapter_cls.default_start_iteration
    report.add(
        "V2G start",
        found,
        f"after args.{name} (read from the training call; the pseudo-view term "
        f"{'tests it' if found else 'does NOT test it here'}); without it: {default}",
        "start_iteration=<the iteration your pseudo-view term starts after>",
    )


def _arity_bugs(klass: type, method: str) -> list[str]:
    """Calls ``self.<name>(...)`` in ``klass.<method>`` that cannot bind to ``klass.<name>``'s signature."""
    func: Any = getattr(klass, method, None)
    try:
        lines, start = inspect.getsourcelines(func)
    except (OSError, TypeError):
        return []
    bugs = []
    for node in ast.walk(ast.parse(textwrap.dedent("".join(lines)))):
        if not (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute)
            and isinstance(node.func.value, ast.Name)
            and node.func.value.id == "self"
        ):
            continue
        target = inspect.getattr_static(klass, node.func.attr, None)
        if (
            not inspect.isfunction(target)
            or any(isinstance(a, ast.Starred) for a in node.args)
            or any(k.arg is None for k in node.keywords)
        ):
            continue
        try:
            inspect.signature(target).bind(None, *node.args, **{k.arg: None for k in node.keywords if k.arg})
        except TypeError:
            params = list(inspect.signature(target).parameters)[1:]
            bugs.append(
                f"{klass.__name__}.{method} (line {start + node.lineno - 1}) calls {node.func.attr} with "
                f"{len(node.args) + len(node.keywords)} arguments, {_where(inspect.unwrap(target))} takes "
                f"({', '.join(params)})"
            )
    return bugs


@contextlib.contextmanager
def _cpu_cuda() -> Iterator[None]:
    """Host camera classes call ``.cuda()``: without a GPU it returns the tensor/module itself meanwhile."""
    if torch.cuda.is_available():
        yield
        return
    owners: tuple[Any, ...] = (torch.Tensor, torch.nn.Module)
    own = [vars(o).get("cuda") for o in owners]  # None: inherited (torch.Tensor's comes from the C base)
    for owner in owners:
        owner.cuda = lambda self, *a, **k: self  # type: ignore[method-assign]
    try:
        yield
    finally:
        for owner, entry in zip(owners, own):
            if entry is None:
                del owner.cuda
            else:
                owner.cuda = entry  # type: ignore[method-assign]


def _snapshot(owners: Sequence[Any]) -> list[tuple[Any, dict[str, Any]]]:
    return [(o, dict(vars(o))) for o in dict.fromkeys(owners)]


def _exact(snapshot: list[tuple[Any, dict[str, Any]]]) -> list[str]:
    """Names whose entry differs (by identity) from the snapshot."""
    bad = []
    for owner, before in snapshot:
        now = vars(owner)
        for key in set(before) | set(now):
            if key not in now or key not in before or now[key] is not before[key]:
                bad.append(f"{getattr(owner, '__name__', owner)}.{key}")
    return bad


def _look_at_c2w(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """OpenCV c2w (x right, y down, z forward) at ``eye`` looking at ``target`` (world up = -y)."""
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(np.array([0.0, -1.0, 0.0]), z)
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    c2w = np.eye(4)
    c2w[:3, :3] = np.stack([x, y, z], 1)
    c2w[:3, 3] = eye
    return c2w


def _arc(count: int, *, radius: float = 3.0, span: float = 0.8, phase: float = 0.0) -> list[np.ndarray]:
    return [
        _look_at_c2w(
            np.array([radius * math.sin(a), -0.3 + 0.1 * math.cos(3 * a), -radius * math.cos(a)]), np.zeros(3)
        )
        for a in np.linspace(phase - span / 2, phase + span / 2, count)
    ]


def _points_in_view(
    c2w: np.ndarray, K: np.ndarray, size: tuple[int, int], n: int = 64, seed: int = 0
) -> torch.Tensor:
    """(n, 3) world points inside the camera's image, at depths 0.5 to 8."""
    rng = np.random.default_rng(seed)
    h, w = size
    uv = rng.uniform([0, 0], [w, h], (n, 2))
    z = rng.uniform(0.5, 8.0, n)
    cam = np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0] * z, (uv[:, 1] - K[1, 2]) / K[1, 1] * z, z], 1)
    return torch.tensor(cam @ c2w[:3, :3].T + c2w[:3, 3])


def _v2g_pixels(cameras: Any, index: int, points: torch.Tensor) -> torch.Tensor:
    K, w2c = cameras.K[index].double().cpu(), cameras.w2c[index].double().cpu()
    cam = points @ w2c[:3, :3].T + w2c[:3, 3]
    uv = cam @ K.T
    return uv[:, :2] / uv[:, 2:3]


def _host_pixels(camera: Any, points: torch.Tensor) -> torch.Tensor:
    """Pixel coordinates (+0.5 centres) as a graphdeco-family rasterizer maps points through the host's camera."""
    fpt = torch.as_tensor(camera.full_proj_transform).double().cpu()
    hom = torch.cat([points, torch.ones(points.shape[0], 1, dtype=torch.float64)], 1) @ fpt
    ndc = hom[:, :2] / hom[:, 3:4]
    size = torch.tensor([float(camera.image_width), float(camera.image_height)], dtype=torch.float64)
    return (ndc + 1.0) * size / 2.0


class _ZeroTeacher:
    """A flow teacher answering zeros: the cache size does not depend on the flow values."""

    def __call__(self, images_a: torch.Tensor, images_b: torch.Tensor) -> torch.Tensor:
        return torch.zeros(images_a.shape[0], 2, *images_a.shape[-2:], device=images_a.device)


class _Recorder:
    """Logs the adapter's announcements in order."""

    def __init__(self) -> None:
        self.events: list[tuple[str, Any]] = []

    def v2g_clip_restored(self, frames: torch.Tensor, cameras: Any, clip_id: str) -> None:
        self.events.append(("clip", (frames, cameras, clip_id)))

    def v2g_pseudo_views_reset(self) -> None:
        self.events.append(("reset", None))

    def clips(self) -> list[tuple[torch.Tensor, Any, str]]:
        return [e[1] for e in self.events if e[0] == "clip"]


def _recorder_plugin() -> Any:
    import v2g

    class Recorder(_Recorder):
        v2g_clip_restored = v2g.hookimpl(_Recorder.v2g_clip_restored)
        v2g_pseudo_views_reset = v2g.hookimpl(_Recorder.v2g_pseudo_views_reset)

    return Recorder()


def _regularizer() -> Any:
    import v2g

    return v2g.V2GRegularizer(v2g.V2GConfig(), teacher=_ZeroTeacher())


def _camera_info(cls: Any, **fields: Any) -> Any:
    """An instance of the host's ``CameraInfo`` (a NamedTuple), the given fields set and the others None."""
    names = getattr(cls, "_fields", None)
    if names is None:
        return cls(**fields)
    return cls(**{n: fields.get(n) for n in names})


def _scaled(size: tuple[int, int], scale: float) -> tuple[int, int]:
    return max(8, round(size[0] * scale)), max(8, round(size[1] * scale))


def _memory_rows(
    report: Report, kind: HostKind, reg: Any, stats: dict[str, Any], frames: torch.Tensor, per_clip: int
) -> None:
    report.add(
        "teacher cache per clip",
        None,
        f"{per_clip / 1e6:.1f} MB CPU ({stats['pairs']} directed pairs, {frames.shape[0]} frames at "
        f"{frames.shape[-2]}x{frames.shape[-1]}; {stats.get('zero_baseline_pairs', 0)} zero-baseline and "
        f"{stats.get('axial_pairs', 0)} axial pairs skipped)",
    )
    memory: dict[str, Any] = getattr(reg, "cache_memory", dict)()
    budget = memory.get("budget_bytes")
    in_ram = (
        kind.clips_per_round
        if budget is None or per_clip == 0
        else min(kind.clips_per_round, budget // per_clip)
    )
    spill = (
        (
            f"; with the regularizer's cache_budget_bytes={budget} ({budget / 2**30:.2f} GiB) {in_ram} stay in RAM, "
            f"{kind.clips_per_round - in_ram} are memory-mapped from spill_dir"
        )
        if budget is not None
        else ""
    )
    report.add(
        "teacher cache per round",
        None,
        f"{per_clip * kind.clips_per_round / 1e6:.1f} MB CPU "
        f"({kind.clips_per_round} clip{'s' if kind.clips_per_round > 1 else ''} per restoration round{spill})",
    )


def _check_clip(
    report: Report,
    label: str,
    recorder: Any,
    before: int,
    frames: torch.Tensor,
    host_cams: list[Any],
    scale_to_frames: tuple[float, float],
    world_points: list[torch.Tensor],
    tol: float,
    hint: str,
) -> tuple[str, Any] | None:
    """Compares the clip V2G received with the frames the host holds and its cameras' projection."""
    clips = recorder.clips()[before:]
    if len(clips) != 1:
        report.add(
            f"{label}: clip reaches V2G",
            False,
            f"{len(clips)} clips announced for one add (expected 1)",
            hint,
        )
        return None
    got_frames, cams, clip_id = clips[0]
    same = tuple(got_frames.shape) == tuple(frames.shape) and torch.equal(
        got_frames.cpu(), frames.clamp(0, 1)
    )
    worst = 0.0
    for t, (cam, pts) in enumerate(zip(host_cams, world_points)):
        host = _host_pixels(cam, pts) * torch.tensor(scale_to_frames, dtype=torch.float64)
        worst = max(worst, float((host - _v2g_pixels(cams, t, pts)).abs().max()))
    ok = same and worst <= tol and (cams.height, cams.width) == tuple(frames.shape[-2:])
    report.add(
        f"{label}: clip reaches V2G",
        ok,
        f"{clip_id}: {frames.shape[0]} frames {'identical, in order' if same else 'DIFFER'}, "
        f"{cams.height}x{cams.width}; host camera vs V2G max {worst:.1e} px (tol {tol:g})",
        hint,
    )
    return clip_id, got_frames


# -- GenFusion / GSFixer -----------------------------------------------------------------------------------------------
def _mode_classes(base: type) -> list[Any]:
    """The restoration modes: every concrete subclass of ``base`` (or ``base`` alone)."""
    found: list[Any] = []
    stack: list[Any] = list(type.__subclasses__(base))
    while stack:
        klass = stack.pop(0)
        if klass not in found:
            found.append(klass)
        stack.extend(type.__subclasses__(klass))
    return found or [base]


def _genfusion_data(
    kind: HostKind, camera_info: Any, layout: str, scale: float, seed: int
) -> tuple[list[Any], torch.Tensor, list[np.ndarray], np.ndarray, tuple[int, int]]:
    """One host-shaped clip: CameraInfo list, the host's frame tensor, c2ws, K and the camera size."""
    T = kind.clip_length
    fh, fw = _scaled(kind.frame_size, scale)
    ch, cw = _scaled(kind.camera_size, scale)
    K = np.array([[0.9 * cw, 0.0, 0.47 * cw], [0.0, 0.9 * cw, 0.53 * ch], [0.0, 0.0, 1.0]])  # crop-shifted
    if T == 49:  # GSFixer: ref -> 16 interpolated -> 17 path -> 16 interpolated -> ref; 15 = 16 and 32 = 33
        path = _arc(17, span=0.5, phase=0.2)
        ref = _arc(1, span=0.0, phase=-0.4)[0]
        c2ws = _interp(ref, path[0], 16) + path + _interp(path[-1], ref, 16)
    else:
        c2ws = _arc(T, phase=0.1 * seed)
    tensor_size = layout == "CTHW"  # GenFusion's pseudo-views carry 0-d tensors, GSFixer's ints
    size = (torch.tensor(cw), torch.tensor(ch)) if tensor_size else (cw, ch)
    infos = [
        _camera_info(
            camera_info,
            uid=None,
            colmapid=None,
            K=K.copy(),
            w2c=np.linalg.inv(c),
            image_name=None,
            image_path=None,
            width=size[0],
            height=size[1],
        )
        for c in c2ws
    ]
    gen = torch.Generator().manual_seed(seed)
    frames = torch.rand(T, 3, fh, fw, generator=gen)
    return infos, frames, c2ws, K, (ch, cw)


def _interp(a: np.ndarray, b: np.ndarray, count: int) -> list[np.ndarray]:
    out = []
    for t in np.linspace(0.0, 1.0, count):
        m = (1 - t) * a + t * b
        u, _, vh = np.linalg.svd(m[:3, :3])
        m[:3, :3] = u @ vh
        out.append(m)
    out[0], out[-1] = a.copy(), b.copy()
    return out


def _check_genfusion_family(
    report: Report, kind: HostKind, found: dict[str, Any], scale: float, tol: float
) -> None:
    from v2g.adapters.genfusion import capture_classes

    adapter_module = importlib.import_module(f"v2g.adapters.{kind.adapter}")
    train, trainer, base, regset = (found[k] for k in ("train_module", "trainer", "outpaint_base", "regset"))
    report_method = found["names"]["train_method"]
    backward = _calls(found["train_method"], "backward")
    file = Path(inspect.getsourcefile(trainer) or "?").name
    report.add(
        "loss hook",
        len(backward) == 1,
        f"{trainer.__name__}.{report_method} calls .backward() {len(backward)}x "
        f"({', '.join(f'{file}:{ln}' for ln, _ in backward)}); V2G is added to that scalar loss",
        "the manual patch (docs/integration) if not exactly 1",
    )
    _start_row(report, found["train_method"], "start_diffusion_iter", adapter_module)
    own = capture_classes(base)
    modes = _mode_classes(base)
    report.add(
        "capture points",
        True,
        ", ".join(f"{k.__name__}.add_trainset ({_where(vars(k)['add_trainset'])})" for k in own),
    )
    owners = [train, trainer, regset, torch.Tensor, *own]
    snapshot = _snapshot(owners)
    reg, recorder = _regularizer(), _recorder_plugin()
    adapter = adapter_module.install(
        reg,
        train_module=train,
        outpaint_base=base,
        regset=regset,
        trainer=found["names"]["trainer"],
        train_method=found["names"]["train_method"],
        render_name=found["names"]["render"],
    )
    adapter.plugin_manager.register(recorder)
    memory = None
    try:
        with _cpu_cuda():
            for seed, mode in enumerate(modes):
                method = mode.add_trainset
                params = list(inspect.signature(inspect.unwrap(method)).parameters)[1:]
                layout = "CTHW" if len(params) >= 4 else "THWC"
                bugs = _arity_bugs(mode, "run")
                if bugs:
                    report.add(
                        f"mode {mode.__name__}",
                        None,
                        f"host bug, this mode cannot run in the host: {'; '.join(bugs)}",
                    )
                infos, frames, c2ws, K, cam_size = _genfusion_data(
                    kind, found["camera_info"], layout, scale, seed
                )
                outpaint = mode.__new__(mode)
                outpaint.scene = SimpleNamespace(regset=regset())
                outpaint.args = SimpleNamespace()
                before_resets = sum(e[0] == "reset" for e in recorder.events)
                outpaint.scene.regset.clear()
                reset_ok = sum(e[0] == "reset" for e in recorder.events) == before_resets + 1
                before, nbytes = len(recorder.clips()), reg.cache_nbytes()
                if layout == "CTHW":
                    args: tuple[Any, ...] = (
                        infos,
                        frames.permute(1, 0, 2, 3).clone(),
                        frames[:, :1].permute(1, 0, 2, 3),
                        0,
                    )
                else:
                    args = (infos, frames.permute(0, 2, 3, 1).clone())
                try:
                    method(outpaint, *args)
                except Exception as e:  # noqa: BLE001 - reported as a row
                    report.add(
                        f"mode {mode.__name__}",
                        False,
                        f"add_trainset raised {type(e).__name__}: {e}",
                        "outpaint_classes=[...]",
                    )
                    continue
                host_cams = [found["host_camera"](info) for info in infos]
                ch, cw = cam_size
                fh, fw = frames.shape[-2:]
                points = [_points_in_view(c, K, cam_size, seed=t) for t, c in enumerate(c2ws)]
                result = _check_clip(
                    report,
                    f"mode {mode.__name__} ({layout})",
                    recorder,
                    before,
                    frames,
                    host_cams,
                    (fw / cw, fh / ch),
                    points,
                    tol,
                    "outpaint_classes=[...]",
                )
                report.add(
                    f"mode {mode.__name__}: reset",
                    reset_ok,
                    f"{regset.__name__}.clear announced a reset",
                    "regset=<the class with clear()>",
                )
                if result is not None and memory is None:
                    memory = (reg.clip_stats(result[0]), result[1], reg.cache_nbytes() - nbytes)
                    adapter.plugin_manager.unregister(reg)  # measured once: the other modes skip the teacher
    finally:
        adapter.uninstall()
    bad = _exact(snapshot)
    report.add(
        "uninstall exact",
        not bad,
        "every wrapped entry restored by identity" if not bad else f"changed: {', '.join(bad)}",
    )
    if memory is not None:
        _memory_rows(report, kind, reg, *memory)


# -- guidedvd ----------------------------------------------------------------------------------------------------------
def _check_guidedvd(report: Report, kind: HostKind, found: dict[str, Any], scale: float, tol: float) -> None:
    from v2g.adapters import viewcrafter

    wrapper_cls, training = found["wrapper_cls"], found["training"]
    backward = _calls(training, "backward")
    report.add(
        "loss hook",
        len(backward) == 1,
        f"{training.__name__} calls .backward() {len(backward)}x (line "
        f"{', '.join(str(ln) for ln, _ in backward)}); V2G is added to that scalar loss",
        "the manual patch (docs/integration/viewcrafter.md) if not exactly 1",
    )
    _start_row(report, training, "start_sample_pseudo", viewcrafter)
    real = {}
    for name in ("preprocess_video_diffusion", "run_video_diffusion"):
        fn = vars(wrapper_cls).get(name)
        ok = callable(fn)
        real[name] = fn
        sig = str(inspect.signature(fn)) if ok else ""
        report.add(
            f"capture point {wrapper_cls.__name__}.{name}",
            ok,
            f"{_where(fn)} {sig}" if ok else "missing",
            "wrapper_cls=<the class holding it>",
        )
    if not all(callable(f) for f in real.values()):
        return
    first = list(inspect.signature(real["preprocess_video_diffusion"]).parameters)[1:2]
    init_src = inspect.getsource(wrapper_cls.__init__) if "__init__" in vars(wrapper_cls) else ""
    has_train_cams = "self.train_cams" in init_src
    report.add(
        "K source",
        has_train_cams,
        f"preprocess_video_diffusion({', '.join(first)}, ...): an index into "
        f"wrapper.train_cams ({'set' if has_train_cams else 'NOT set'} in {wrapper_cls.__name__}.__init__)",
        "intrinsics=fn(wrapper, *args, **kwargs) -> (K, H, W)",
    )
    T = kind.clip_length
    vh, vw = _scaled(kind.frame_size, scale)
    th, tw = _scaled(kind.camera_size, scale)
    fov_x, fov_y = 2 * math.atan(tw / (2 * 0.8 * tw)), 2 * math.atan(th / (2 * 0.8 * tw))
    c2ws = np.stack(_arc(T, span=0.6))
    gen = torch.Generator().manual_seed(0)
    clip = torch.rand(T, 3, vh, vw, generator=gen)

    @functools.wraps(real["preprocess_video_diffusion"])
    def preprocess(
        self: Any, which_train_view: Any = 0, defined_camera_traj_c2ws: Any = None, *a: Any, **k: Any
    ) -> Any:  # host-shaped: renders [T, H, W, 3], camera_traj_c2ws [T, 4, 4] (torch)
        return torch.zeros(T, vh, vw, 3), torch.as_tensor(defined_camera_traj_c2ws, dtype=torch.float32)

    @functools.wraps(real["run_video_diffusion"])
    def diffusion(self: Any, point_cloud_render_results: Any, *a: Any, **k: Any) -> Any:
        return clip.clone()  # [T, 3, h, w] in [0, 1] at the video model's size

    owners = [found["train_module"], wrapper_cls, torch.Tensor]
    got = None
    wrapper_cls.preprocess_video_diffusion, wrapper_cls.run_video_diffusion = preprocess, diffusion
    try:
        snapshot = _snapshot(owners)
        reg, recorder = _regularizer(), _recorder_plugin()
        adapter = viewcrafter.install(
            reg,
            train_module=found["train_module"],
            wrapper_cls=wrapper_cls,
            training=found["names"]["training"],
            render_name=found["names"]["render"],
        )
        adapter.plugin_manager.register(recorder)
        try:
            wrapper = wrapper_cls.__new__(wrapper_cls)
            wrapper.train_cams = [
                _camera_info(
                    found["camera_info"],
                    fid=0,
                    uid=i,
                    R=np.eye(3),
                    T=np.zeros(3),
                    FovX=fov_x,
                    FovY=fov_y,
                    width=tw,
                    height=th,
                )
                for i in range(3)
            ]
            which_train_view = [0, 2, 1].pop()  # vd_generated_indices.pop(): a python int
            pc_render_results, camera_traj_c2ws = wrapper.preprocess_video_diffusion(
                which_train_view, torch.from_numpy(c2ws), pc_render_single_view=True
            )
            camera_traj_c2ws = camera_traj_c2ws.cpu().numpy()  # the host turns it into numpy here
            resets_before, nbytes = sum(e[0] == "reset" for e in recorder.events), reg.cache_nbytes()
            result = wrapper.run_video_diffusion(
                pc_render_results,
                guidance_images=torch.zeros(T, 3, th, tw),
                guidance_masks=None,
                guidance_depths=None,
                no_guidance=False,
            )
            order = [e[0] for e in recorder.events]
            reset_ok = sum(e == "reset" for e in order) == resets_before + 1 and order[-2:] == [
                "reset",
                "clip",
            ]
            host_frames = F.interpolate(
                result.to(torch.float32), size=(th, tw), mode="bilinear", align_corners=False
            )
            with _cpu_cuda():
                host_cams = []
                for c2w in camera_traj_c2ws:
                    w2c = np.linalg.inv(c2w)
                    host_cams.append(
                        found["host_camera"](
                            R=w2c[:3, :3].T,
                            T=w2c[:3, 3],
                            FoVx=fov_x,
                            FoVy=fov_y,
                            width=tw,
                            height=th,
                            pseudo_gt=None,
                        )
                    )
            K = np.array(
                [
                    [tw / (2 * math.tan(fov_x / 2)), 0, tw / 2],
                    [0, th / (2 * math.tan(fov_y / 2)), th / 2],
                    [0, 0, 1],
                ]
            )
            points = [
                _points_in_view(c.astype(np.float64), K, (th, tw), seed=t)
                for t, c in enumerate(camera_traj_c2ws)
            ]
            got = _check_clip(
                report,
                f"trajectory of train view {which_train_view}",
                recorder,
                0,
                host_frames,
                host_cams,
                (1.0, 1.0),
                points,
                tol,
                "intrinsics=, c2ws_from=, frames_from=",
            )
            per_clip = reg.cache_nbytes() - nbytes
            stats = reg.clip_stats(got[0]) if got is not None else {}
            report.add(
                "reset",
                reset_ok,
                "announced once the new clip was extracted (after run_video_diffusion), "
                "not at preprocess_video_diffusion",
                "",
            )
        finally:
            adapter.uninstall()
        bad = _exact(snapshot)
        report.add(
            "uninstall exact",
            not bad,
            "every wrapped entry restored by identity" if not bad else f"changed: {', '.join(bad)}",
        )
    finally:
        for name, fn in real.items():
            setattr(wrapper_cls, name, fn)
    report.add(
        "real wrapper methods back",
        all(vars(wrapper_cls)[n] is f for n, f in real.items()),
        "the check's host-shaped bodies were removed again",
    )
    if got is not None:
        _memory_rows(report, kind, reg, stats, got[1], per_clip)


# -- entry points ------------------------------------------------------------------------------------------------------
def _root_for(kind: HostKind, path: Path) -> Path:
    module = kind.targets["train_module"].replace(".", "/") + ".py"
    for sub in kind.subdirs:
        if (path / sub / module).exists():
            return path / sub
    return path


def check_host(
    kind: str,
    path: str | Path,
    *,
    targets: dict[str, str] | None = None,
    stub: Sequence[str] = (),
    scale: float = 1.0,
    tol: float = 1e-3,
    code_root: str | Path | None = None,
) -> Report:
    """Runs the checks on the checkout at ``path``; returns the :class:`Report` (``report.ok``, ``report.table()``).

    Args:
        kind: ``genfusion``, ``gsfixer`` or ``guidedvd`` (``viewcrafter``).
        path: the host checkout (its root or the folder of the training module).
        targets: overrides of :attr:`HostKind.targets` (role -> ``"module:Attr"``), for forks that moved things.
        stub: further module names to stub.
        scale: frame and camera sizes times ``scale`` (1 = the host's; smaller is faster).
        tol: camera agreement tolerance in pixels.
        code_root: the folder of the host's own code (default the training module's folder).
    """
    spec = HOSTS.get(kind)
    if spec is None:
        raise ConfigError(f"check_host: unknown kind {kind!r}; expected one of {sorted(HOSTS)}.", actual=kind)
    if not isinstance(scale, (int, float)) or not 0 < scale <= 4:
        raise ConfigError(f"check_host: expected scale in (0, 4], got {scale!r}.", actual=scale)
    base = Path(path)
    if not base.is_dir():
        raise ConfigError(
            f"check_host: {str(base)!r} is not a folder; pass the host checkout.", actual=str(base)
        )
    root = _root_for(spec, base)
    wanted = {**spec.targets, **(targets or {})}
    report = Report(spec.name, str(root))
    with contextlib.ExitStack() as stack:
        stack.enter_context(warnings.catch_warnings())
        warnings.simplefilter(
            "ignore", V2GAdapterWarning
        )  # "the loss hook never ran": the check drives no training
        stack.enter_context(contextlib.redirect_stdout(sys.stderr))  # the host's prints stay out of the table
        state = stack.enter_context(host_modules(root, stub=(*spec.stub, *stub), code_root=code_root))
        # the attribute names install() looks up (a function's __name__ may differ from the name it is imported as)
        found: dict[str, Any] = {
            "names": {k: v.rpartition(":")[2].rpartition(".")[2] for k, v in wanted.items()}
        }
        try:
            import_host_module(state, wanted["train_module"].partition(":")[0])
        except Exception as e:  # noqa: BLE001 - the first row says why
            report.add(
                f"import {wanted['train_module']}",
                False,
                f"{type(e).__name__}: {e}",
                "--stub <module> for a dependency that cannot be imported here",
            )
            report.stubbed = list(state.stubbed)
            return report
        for role, target in wanted.items():
            try:
                found[role] = _resolve(state, target)
                report.add(f"patch point {role}", True, f"{target} ({_where(found[role])})")
            except (ImportError, AttributeError) as e:
                report.add(f"patch point {role}", False, f"{target} missing ({e})", _HINTS.get(role, ""))
        if all(r.status == "ok" for r in report.rows):
            found["trainer_name"] = found["names"].get("trainer")
            check = _check_guidedvd if spec.adapter == "viewcrafter" else _check_genfusion_family
            try:
                check(report, spec, found, scale, tol)
            except Exception as e:  # noqa: BLE001 - reported as a failed row
                report.add("drive", False, f"{type(e).__name__}: {e}")
        report.stubbed = list(state.stubbed)
    return report


def _target(text: str) -> tuple[str, str]:
    role, sep, target = text.partition("=")
    if not sep or not role or not target:
        raise argparse.ArgumentTypeError(f"expected ROLE=module:Attr, got {text!r}")
    return role, target


def main(argv: Sequence[str] | None = None) -> int:
    """``v2g check-host KIND PATH [--target ROLE=module:Attr] [--stub NAME] [--scale S] [--tol PX]``."""
    parser = argparse.ArgumentParser(prog="v2g", description="v2g host tools")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("check-host", help="check that a v2g adapter fits a host checkout (e.g. your fork)")
    p.add_argument("kind", choices=sorted(HOSTS))
    p.add_argument("path", help="the host checkout (root, or the folder of its training module)")
    p.add_argument(
        "--target",
        action="append",
        type=_target,
        default=[],
        help=f"override where a patch point lives, ROLE=module:Attr (roles: {', '.join(_HINTS)})",
    )
    p.add_argument("--stub", action="append", default=[], help="a further module to stub")
    p.add_argument("--scale", type=float, default=1.0, help="frame sizes times this (default 1: the host's)")
    p.add_argument("--tol", type=float, default=1e-3, help="camera agreement tolerance in pixels")
    args = parser.parse_args(argv)
    try:
        report = check_host(
            args.kind, args.path, targets=dict(args.target), stub=args.stub, scale=args.scale, tol=args.tol
        )
    except ConfigError as e:
        print(f"v2g check-host: {e}", file=sys.stderr)
        return 2
    print(report.table())
    return 0 if report.ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
