"""``G2VRestorer``: the pipeline's restorer protocol (``restore(ClipToRestore) -> (T, 3, H, W)``) backed by
G2V.

The model runs at its trained size (49 frames at 480x720 for CogVideoX-5B-I2V, whose learned positional
embedding fixes it). A clip of another length or size is resampled to it (frames picked along the clip, pixels
resized, intrinsics scaled) and the result is mapped back (nearest model frame, bilinear resize). The endpoint
references are ``clip.references[0]`` and ``clip.references[T - 1]``; a missing one falls back to the rendered
frame (recorded in ``last_info``). Prompts: the user's ``prompt``, else a captioner on the first reference,
else empty; the quality suffix is always appended.

CLI (wired by the pipeline): ``--restorer g2v --g2v-weights CKPT --g2v-base COGVIDEOX_DIR --g2v-dino DINO_DIR
[--g2v-depth-model DIR] [--g2v-captioner DIR | --g2v-prompt TEXT] [--g2v-steps 50] [--g2v-guidance 6.0]
[--g2v-offload] [--g2v-seed 0]``; see :func:`add_cli_args` and :meth:`G2VRestorerConfig.from_cli_args`.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor

from v2g.errors import ConfigError, MissingWeightsError

from ._deps import load_local_model, require
from .pipeline import G2VPipeline

__all__ = [
    "G2VRestorer",
    "G2VRestorerConfig",
    "TransformersCaptioner",
    "add_cli_args",
    "default_teacher",
    "load_components",
    "make_g2v_restorer",
    "register_g2v_restorer",
]

_DTYPES = {"bf16": torch.bfloat16, "fp16": torch.float16, "fp32": torch.float32}


@dataclass
class G2VRestorerConfig:
    """Everything the G2V restorer needs (all paths local; nothing is downloaded).

    Attributes:
        weights: the G2V checkpoint (safetensors).
        base: the CogVideoX-5B-I2V diffusers folder.
        dino: the DINOv2 ViT-L/14 folder.
        depth_model: a Depth-Anything-style folder (transformers), or None (M^D from coverage, G^D from render
            depth).
        captioner: a BLIP-2 folder (transformers), or None.
        prompt: a fixed prompt (wins over the captioner).
        steps: DDIM steps (50).
        guidance: classifier-free guidance scale (6.0).
        seed: sampling seed (per clip: seed + a hash of the clip id).
        device: ``"cuda"`` or ``"cpu"``.
        dtype: ``"bf16"``, ``"fp16"`` or ``"fp32"``.
        offload: keep components on the CPU except while they run.
        vae_tiling, vae_slicing: diffusers' VAE memory options.
    """

    weights: str | None = None
    base: str | None = None
    dino: str | None = None
    depth_model: str | None = None
    captioner: str | None = None
    prompt: str | None = None
    steps: int = 50
    guidance: float = 6.0
    seed: int = 0
    device: str = "cuda"
    dtype: str = "bf16"
    offload: bool = False
    vae_tiling: bool = True
    vae_slicing: bool = True

    def __post_init__(self) -> None:
        if self.dtype not in _DTYPES:
            raise ConfigError(
                f"G2VRestorerConfig: dtype must be one of {sorted(_DTYPES)}, got {self.dtype!r}."
            )
        if self.steps < 1 or self.guidance < 0:
            raise ConfigError(
                f"G2VRestorerConfig: need steps >= 1 and guidance >= 0, got {self.steps}, {self.guidance}."
            )

    def check_paths(self) -> None:
        """Raise :class:`MissingWeightsError` naming every required path that is missing."""
        missing = []
        if not self.weights or not Path(self.weights).is_file():
            missing.append(f"--g2v-weights (G2V checkpoint .safetensors; got {self.weights!r})")
        if not self.base or not (Path(self.base) / "transformer").is_dir():
            missing.append(f"--g2v-base (CogVideoX-5B-I2V diffusers folder; got {self.base!r})")
        if not self.dino or not (Path(self.dino) / "config.json").is_file():
            missing.append(f"--g2v-dino (DINOv2 ViT-L/14 transformers folder; got {self.dino!r})")
        for flag, p in (("--g2v-depth-model", self.depth_model), ("--g2v-captioner", self.captioner)):
            if p is not None and not (Path(p) / "config.json").is_file():
                missing.append(f"{flag} (transformers folder with config.json; got {p!r})")
        if missing:
            raise MissingWeightsError("G2VRestorer: missing local weights: " + "; ".join(missing) + ".")

    @classmethod
    def from_cli_args(cls, args: argparse.Namespace) -> G2VRestorerConfig:
        """Build from a namespace with ``g2v_*`` attributes (see :func:`add_cli_args`) and an optional
        ``device``."""
        kw: dict[str, Any] = {}
        for f in fields(cls):
            v = getattr(args, f"g2v_{f.name}", None)
            if v is not None:
                kw[f.name] = v
        if getattr(args, "device", None) and "device" not in kw:
            kw["device"] = str(args.device)
        return cls(**kw)


def add_cli_args(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``--g2v-*`` flags to a parser (defaults None: the config's defaults apply)."""
    g = parser.add_argument_group("G2V restorer")
    g.add_argument("--g2v-weights", default=None, help="G2V checkpoint (.safetensors)")
    g.add_argument("--g2v-base", default=None, help="local CogVideoX-5B-I2V diffusers folder")
    g.add_argument("--g2v-dino", default=None, help="local DINOv2 ViT-L/14 folder")
    g.add_argument(
        "--g2v-depth-model", dest="g2v_depth_model", default=None, help="local Depth-Anything-style folder"
    )
    g.add_argument("--g2v-captioner", default=None, help="local BLIP-2 folder")
    g.add_argument("--g2v-prompt", default=None, help="fixed prompt (instead of a captioner)")
    g.add_argument("--g2v-steps", type=int, default=None)
    g.add_argument("--g2v-guidance", type=float, default=None)
    g.add_argument("--g2v-seed", type=int, default=None)
    g.add_argument("--g2v-dtype", default=None, choices=sorted(_DTYPES))
    g.add_argument("--g2v-offload", action="store_true", default=None)
    return parser


def default_teacher() -> Callable[[Tensor, Tensor], Tensor]:
    """``v2g.DISTeacher()`` (the core's classical flow teacher), or a clear error when the core lacks it."""
    import v2g

    cls = getattr(v2g, "DISTeacher", None)
    if cls is None:
        raise MissingWeightsError(
            "G2V: no flow teacher given and v2g.DISTeacher is unavailable; pass teacher=..."
        )
    return cls()


class TransformersCaptioner:
    """BLIP-2 (or any transformers image-to-text model) from a local folder: ``captioner(image (3, H, W)) ->
    str``."""

    def __init__(self, path: str | Path, device: str = "cpu", dtype: torch.dtype = torch.float32) -> None:
        self.model = (
            load_local_model(
                path,
                "Blip2ForConditionalGeneration",
                what="TransformersCaptioner",
                flag="--g2v-captioner",
                example="Salesforce/blip2-opt-2.7b",
            )
            .to(device, dtype)
            .eval()
        )
        self.processor = require("transformers").AutoProcessor.from_pretrained(
            str(path), local_files_only=True
        )
        self.device, self.dtype = device, dtype

    @torch.no_grad()
    def __call__(self, image: Tensor) -> str:
        inputs = self.processor(
            images=(image.clamp(0, 1) * 255).byte().permute(1, 2, 0).cpu().numpy(), return_tensors="pt"
        )
        ids = self.model.generate(
            pixel_values=inputs["pixel_values"].to(self.device, self.dtype), max_new_tokens=40
        )
        return self.processor.batch_decode(ids, skip_special_tokens=True)[0].strip()


def load_components(
    base: str,
    dino: str,
    depth_model: str | None,
    g2v_weights: str | None,
    *,
    teacher: Any,
    device: str = "cuda",
    dtype: torch.dtype = torch.bfloat16,
    offload: bool = False,
) -> G2VPipeline:
    """A pipeline for building datasets: VAE, T5, DINOv2, depth, teacher; the G2V model only when weights are
    given."""
    from .mono_depth import TransformersDepthProvider

    depth = TransformersDepthProvider(path=depth_model).to(device) if depth_model else None
    if g2v_weights:
        return G2VPipeline.from_pretrained(
            base, g2v_weights, dino, teacher=teacher, depth=depth, device=device, dtype=dtype, offload=offload
        )
    from .ref_attention import DinoReferenceEncoder

    diffusers, transformers = require("diffusers"), require("transformers")
    root = Path(base)
    if not (root / "vae").is_dir() or not (root / "text_encoder").is_dir():
        raise MissingWeightsError(
            f"load_components: {str(root)!r} lacks vae/ or text_encoder/ (a CogVideoX-5B-I2V folder)."
        )
    kw = {"torch_dtype": dtype, "local_files_only": True}
    vae = diffusers.AutoencoderKLCogVideoX.from_pretrained(str(root), subfolder="vae", **kw).eval()
    vae.enable_tiling()
    tok = transformers.AutoTokenizer.from_pretrained(str(root), subfolder="tokenizer", local_files_only=True)
    te = (
        transformers.T5EncoderModel.from_pretrained(str(root), subfolder="text_encoder", **kw)
        .eval()
        .to(device)
    )

    @torch.no_grad()
    def encode_prompt(prompts: list[str]) -> Tensor:
        ids = tok(
            prompts, padding="max_length", max_length=226, truncation=True, return_tensors="pt"
        ).input_ids
        return te(ids.to(device))[0]

    pipe = G2VPipeline(
        None,
        vae,
        None,
        DinoReferenceEncoder(path=dino),
        teacher,
        encode_prompt,
        depth,
        device,
        dtype,
        offload,
    )
    return pipe.place()


class G2VRestorer:
    """The G2V restorer (``name = "g2v"``).

    Args:
        config: paths and sampling options.
        pipeline: an already built :class:`G2VPipeline` (tests pass the tiny one); None: built from ``config``
            on first use (the paths are checked at construction).
        teacher: the FlowTeacher for Q^F's flow; default ``v2g.DISTeacher()``.
        captioner: ``f(image (3, H, W)) -> str``; default: loaded from ``config.captioner`` when given.
    """

    name = "g2v"

    def __init__(
        self,
        config: G2VRestorerConfig | None = None,
        *,
        pipeline: G2VPipeline | None = None,
        teacher: Callable[[Tensor, Tensor], Tensor] | None = None,
        captioner: Callable[[Tensor], str] | None = None,
    ) -> None:
        self.config = config or G2VRestorerConfig()
        if pipeline is None:
            self.config.check_paths()
        self._pipe = pipeline
        self._teacher = teacher
        self._captioner = captioner
        self.last_info: dict[str, Any] = {}

    @classmethod
    def from_cli_args(cls, args: argparse.Namespace, **kw: Any) -> G2VRestorer:
        return cls(G2VRestorerConfig.from_cli_args(args), **kw)

    @property
    def pipeline(self) -> G2VPipeline:
        if self._pipe is None:
            c = self.config
            from .mono_depth import TransformersDepthProvider

            depth = TransformersDepthProvider(path=c.depth_model).to(c.device) if c.depth_model else None
            self._pipe = G2VPipeline.from_pretrained(
                c.base,
                c.weights,
                c.dino,
                teacher=self._teacher or default_teacher(),
                depth=depth,
                device=c.device,  # type: ignore[arg-type]
                dtype=_DTYPES[c.dtype],
                offload=c.offload,
                vae_tiling=c.vae_tiling,
                vae_slicing=c.vae_slicing,
            )
            if self._captioner is None and c.captioner and not c.prompt:
                self._captioner = TransformersCaptioner(c.captioner, device=c.device)
        return self._pipe

    def model_size(self) -> tuple[int, int, int]:
        """(T, H, W) the model runs at (from the transformer's sample size: 49, 480, 720 for 5B-I2V)."""
        tc = self.pipeline.model.transformer.config
        return int(tc.sample_frames), 8 * int(tc.sample_height), 8 * int(tc.sample_width)

    def restore(self, clip: Any) -> Tensor:
        """Restore a ``ClipToRestore``: (T, 3, H, W) in [0, 1] on the clip's device and dtype."""
        from ..data.cameras import camera_tensors

        pipe = self.pipeline
        T, _, H, W = clip.frames.shape
        Tm, Hm, Wm = self.model_size()
        idx = torch.linspace(0, T - 1, Tm).round().long()
        dev = clip.frames.device

        def rs(x: Tensor, mode: str) -> Tensor:
            x = x[idx.to(x.device)].float()
            return F.interpolate(
                x, size=(Hm, Wm), mode=mode, **({"align_corners": False} if mode == "bilinear" else {})
            )

        frames, depths, alphas = (
            rs(clip.frames, "bilinear").clamp(0, 1),
            rs(clip.depths, "nearest"),
            rs(clip.alphas, "bilinear"),
        )
        K, w2c = camera_tensors(clip.cameras)
        K = K[idx.to(K.device)].float().clone()
        K[:, 0] *= Wm / W
        K[:, 1] *= Hm / H
        refs, used = [], []
        for i in (0, T - 1):
            r = clip.references.get(i)
            used.append(r is not None)
            r = clip.frames[i] if r is None else r
            refs.append(
                F.interpolate(r[None].float(), size=(Hm, Wm), mode="bilinear", align_corners=False)[0].clamp(
                    0, 1
                )
            )
        refs_t = torch.stack(refs)
        prompt = self.config.prompt
        if prompt is None and self._captioner is not None:
            prompt = self._captioner(refs_t[0])
        g = torch.Generator().manual_seed(self.config.seed + sum(map(ord, str(clip.clip_id))))
        out = pipe(
            frames.to(pipe.device),
            depths.to(pipe.device),
            refs_t.to(pipe.device),
            alphas=alphas.to(pipe.device),
            cameras=(K.to(pipe.device), w2c[idx.to(w2c.device)].float().to(pipe.device)),
            prompt=prompt or "",
            num_inference_steps=self.config.steps,
            guidance_scale=self.config.guidance,
            generator=g,
        )
        back = torch.round(torch.arange(T, dtype=torch.float64) * (Tm - 1) / max(T - 1, 1)).long()
        res = F.interpolate(
            out.float()[back.to(out.device)], size=(H, W), mode="bilinear", align_corners=False
        )
        self.last_info = {"model_size": (Tm, Hm, Wm), "references_used": used, "prompt": prompt or ""}
        return res.clamp(0, 1).to(dev, clip.frames.dtype)


def make_g2v_restorer(**options: Any) -> G2VRestorer:
    """Registry factory: ``make_g2v_restorer(weights=..., base=..., dino=..., ...)`` with
    :class:`G2VRestorerConfig` field names (also usable as ``--restorer
    v2g.reference_pipelines.g2v.restorer:make_g2v_restorer``).

    Raises:
        ConfigError: an option is not a config field.
    """
    known = {f.name for f in fields(G2VRestorerConfig)}
    unknown = sorted(set(options) - known)
    if unknown:
        raise ConfigError(f"make_g2v_restorer: unknown options {unknown}; known: {sorted(known)}.")
    return G2VRestorer(G2VRestorerConfig(**options))


def register_g2v_restorer() -> None:
    """Register ``make_g2v_restorer`` as ``"g2v"`` in the pipeline's restorer registry (idempotent)."""
    from ..restorers.registry import register_restorer

    register_restorer("g2v", make_g2v_restorer, replace=True)
