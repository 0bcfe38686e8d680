"""``V2GConfig``: every number of the V2G regularizer, with the paper's values as defaults (appendix B)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

from v2g.arbitration import check_relative_margin
from v2g.errors import ConfigError
from v2g.flow import DEFAULT_OCCLUSION_RTOL

__all__ = ["V2GConfig"]


@dataclass(frozen=True)
class V2GConfig:
    """Configuration of :class:`v2g.V2GRegularizer`.

    Attributes:
        lambda_v2g: weight of the V2G term after warm-up (paper: 0.014).
        warmup_updates: linear warm-up length in *valid* updates (paper: 100).
        cap_ratio: the weighted term is capped at ``cap_ratio`` x the current base loss (paper: 0.9).
        gamma: confidence exponent in ``W = M^T M^G C^gamma`` (paper: 1.5).
        beta: Smooth-L1 transition in (reference) pixels (paper: 1).
        eps: lower clamp of the loss normaliser (paper: 1e-6).
        max_flow_px: teacher flows longer than this are invalid, in reference pixels (paper: 96).
        cycle_ratio: cycle-error limit as a fraction of min(H, W) (paper: 0.08).
        min_confidence: confidences below this are invalid (paper: 0.4).
        cycle_sigma_ratio: scale of the confidence's cycle term, fraction of min(H, W) (ours; see
            :func:`v2g.teacher_reliability`); ``None`` calibrates it to the cycle limit (:attr:`cycle_sigma`).
        magnitude_sigma_px: scale of the confidence's magnitude term in reference pixels (ours: 2 x 96).
        strides: temporal strides of the drawn pairs (paper: 1 or 2).
        reference_width: flows and the 96 px limit are rescaled to this image width before the loss, so lambda means
            the same at any resolution (default: the paper's 720 px clips; at 720 px wide frames nothing changes).
            ``None`` keeps raw pixels of the frames as given.
        occlusion_rtol: relative depth tolerance of the occlusion test of M^G (ours).
        min_alpha: source pixels whose rendered alpha is below this have no defined depth (ours; mirrors the
            evaluation's opacity rule 0.05). Only used when the depth source returns alpha.
        min_baseline: pairs whose camera centres are closer than this (world units) and whose rotations differ by
            less than ``1e-6`` rad are zero-baseline and skipped.
        bidirectional: also draw the reversed direction j -> i of a pair (teacher flow of both directions is
            computed anyway for the cycle check).
        seed: seed of the pair sampler.
        arbitration_margin: trust gate (ours, default 0.01; ``None`` = off): the teacher's flow supervises a pixel
            only where it explains the restored target frame better than the current geometry's flow, by this
            margin of the 3 x 3 mean absolute colour residual (intensity in [0, 1]); full weight at twice the
            margin (:mod:`v2g.arbitration`). Needs the clip's frames, which the regularizer then keeps (uint8).
        arbitration_window: box size of the arbitration residuals in pixels (odd).
        arbitration_relative_margin: the arbitration also asks the teacher to win by this fraction of the
            geometry's residual, in (0, 0.5) (ours, opt-in; default ``None`` = absolute margin only;
            :func:`v2g.arbitration.arbitration_weight`). With ``arbitration_margin=0.0025`` and 0.3 the orbit
            scenes gained 2-10 points of Geo. Avg more and the forward-facing ones a little, but the demo at 9
            views lost 16.4 % on one seed of five (reproducibly) and a forward-facing scene 0.36 dB of PSNR at 3
            views (3 seeds), so it is not the default (``docs/core.md``).
        edge_rtol: occlusion-boundary gate (ours, default 0.1; ``None`` = off): no supervision within
            ``edge_radius`` pixels of a relative depth jump above this in the rendered source depth, or in the
            rendered target depth at the teacher's landing point (:mod:`v2g.edges`).
        edge_radius: half-width of that band in pixels of the render grid.
        reliability_weight: scale the term by the step's measured teacher reliability R, the share of the
            confident, valid teacher mass that survives the gates (ours, default on; :mod:`v2g.reliability`).
        infinity_parallax_px: infinity rule (ours, default 0.5; ``None`` = off): a source pixel whose teacher
            parallax over all of its frame's pairs (:func:`v2g.parallax.teacher_parallax`) is below this many pixels
            of the teacher's frames is consistent with infinite depth (sky, far background), which no finite depth
            can follow: it leaves the loss but stays in the reliability's base mass, so the term fades with it and
            no other pixel's gradient grows. The far mask is computed once, when a clip is added.
        axial_extent: forward-motion rule (ours, opt-in; default ``None`` = off): a pair whose epipole, the focus
            of expansion of the motion between its frames, lies in either frame within this multiple of the
            half-image about the image centre (1.0: inside the image; :func:`v2g.pairs.epipole_extent`) is not drawn.
            Near the epipole the flow has no parallax and around it the motion is a zoom, where the teacher was
            closer to the true flow than the geometry on only 24-41 % of its gated weight; measured on the bench and
            not adopted (the forward scene lost geometry with it, ``docs/core.md``).
        infinity_radius: the far mask is dilated by this many pixels of the render grid (default 0: measured worse at
            2 and 4 on the forward scene, ``docs/core.md``).

    The three trust gates are on by default since the full-schedule bench (``docs/bench.md``): better geometry than
    the loss without them wherever the two differed by more than the seed spread, and no measured row with less
    geometry than the pipeline without V2G. :meth:`ungated` gives the loss without them, :meth:`paper` appendix B
    exactly.
    """

    lambda_v2g: float = 0.014
    warmup_updates: int = 100
    cap_ratio: float = 0.9
    gamma: float = 1.5
    beta: float = 1.0
    eps: float = 1e-6
    max_flow_px: float = 96.0
    cycle_ratio: float = 0.08
    min_confidence: float = 0.4
    cycle_sigma_ratio: float | None = 0.02
    magnitude_sigma_px: float = 192.0
    strides: tuple[int, ...] = (1, 2)
    reference_width: float | None = 720.0
    occlusion_rtol: float = DEFAULT_OCCLUSION_RTOL
    min_alpha: float = 0.05
    min_baseline: float = 1e-6
    bidirectional: bool = True
    seed: int = 0
    arbitration_margin: float | None = 0.01
    arbitration_window: int = 3
    arbitration_relative_margin: float | None = None
    edge_rtol: float | None = 0.1
    edge_radius: int = 1
    reliability_weight: bool = True
    infinity_parallax_px: float | None = 0.5
    infinity_radius: int = 0
    axial_extent: float | None = None

    @classmethod
    def trust(cls, **overrides: Any) -> V2GConfig:
        """The trust gates on: arbitration margin 0.01, edge band (10 %, 1 px) and the reliability weight, which
        are the defaults (this name stays for code written while they were opt-in); ``overrides`` set any other
        field."""
        base: dict[str, Any] = {"arbitration_margin": 0.01, "edge_rtol": 0.1, "reliability_weight": True}
        base.update(overrides)
        return cls(**base)

    @classmethod
    def ungated(cls, **overrides: Any) -> V2GConfig:
        """The defaults without the trust gates (no arbitration, no edge band, no reliability weight, no infinity
        rule): the loss the regularizer computed before they existed, weighted by the confidence and bounded by the
        cap only."""
        base: dict[str, Any] = {
            "arbitration_margin": None,
            "edge_rtol": None,
            "reliability_weight": False,
            "infinity_parallax_px": None,
        }
        base.update(overrides)
        return cls(**base)

    @classmethod
    def paper(cls, **overrides: Any) -> V2GConfig:
        """Appendix B exactly: flows in raw pixels, forward flow as the only teacher (the reverse flow serves the
        cycle check), no trust gates, no reliability weight, and the confidence calibrated so that the 0.08
        min(H, W) cycle limit and the 0.4 minimum confidence coincide at zero flow (``cycle_sigma_ratio=None``)."""
        base: dict[str, Any] = {
            "reference_width": None,
            "bidirectional": False,
            "arbitration_margin": None,
            "edge_rtol": None,
            "reliability_weight": False,
            "cycle_sigma_ratio": None,
            "infinity_parallax_px": None,
        }
        base.update(overrides)
        return cls(**base)

    @property
    def cycle_sigma(self) -> float:
        """The confidence's cycle scale as a fraction of min(H, W); with ``cycle_sigma_ratio=None`` it is
        ``cycle_ratio / ln(1 / min_confidence)``, so that ``C = min_confidence`` exactly at the cycle limit."""
        if self.cycle_sigma_ratio is not None:
            return float(self.cycle_sigma_ratio)
        return (
            float(self.cycle_ratio) / math.log(1.0 / self.min_confidence)
            if 0 < self.min_confidence < 1
            else float(self.cycle_ratio)
        )

    def __post_init__(self) -> None:
        positive: tuple[str, ...] = (
            "cap_ratio",
            "beta",
            "eps",
            "max_flow_px",
            "cycle_ratio",
            "magnitude_sigma_px",
        )
        positive += tuple(
            n
            for n in (
                "cycle_sigma_ratio",
                "arbitration_margin",
                "edge_rtol",
                "infinity_parallax_px",
                "axial_extent",
            )
            if getattr(self, n) is not None
        )
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(
                    f"V2GConfig: expected {name} > 0, got {value!r}.", expected="> 0", actual=value
                )
        for name in ("lambda_v2g", "gamma", "occlusion_rtol", "min_alpha", "min_baseline"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ConfigError(
                    f"V2GConfig: expected {name} >= 0, got {value!r}.", expected=">= 0", actual=value
                )
        if not (isinstance(self.warmup_updates, int) and self.warmup_updates >= 0):
            raise ConfigError(
                f"V2GConfig: expected warmup_updates to be an int >= 0, got {self.warmup_updates!r}."
            )
        if not 0.0 <= self.min_confidence <= 1.0:
            raise ConfigError(f"V2GConfig: expected min_confidence in [0, 1], got {self.min_confidence!r}.")
        strides = tuple(self.strides)
        if not strides or any((not isinstance(s, int)) or s < 1 for s in strides):
            raise ConfigError(f"V2GConfig: expected strides to be positive ints, got {self.strides!r}.")
        object.__setattr__(self, "strides", strides)
        for name in ("arbitration_window", "edge_radius", "infinity_radius"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= (1 if name == "arbitration_window" else 0)):
                raise ConfigError(
                    f"V2GConfig: expected {name} to be an int >= "
                    f"{1 if name == 'arbitration_window' else 0}, got {value!r}."
                )
        if self.arbitration_window % 2 == 0:
            raise ConfigError(
                f"V2GConfig: expected an odd arbitration_window, got {self.arbitration_window}."
            )
        check_relative_margin(self.arbitration_relative_margin, "V2GConfig: arbitration_relative_margin")
        if self.arbitration_relative_margin is not None and self.arbitration_margin is None:
            raise ConfigError(
                "V2GConfig: arbitration_relative_margin refines the arbitration, which is off "
                "(arbitration_margin=None); set arbitration_margin too, or leave arbitration_relative_margin None."
            )
        if self.reference_width is not None and not (self.reference_width > 0):
            raise ConfigError(
                f"V2GConfig: expected reference_width > 0 or None, got {self.reference_width!r}."
            )

    def flow_scale(self, width: int) -> float:
        """Factor from pixels of a ``width``-wide frame to reference pixels (1 without a reference width)."""
        return 1.0 if self.reference_width is None else float(self.reference_width) / float(width)

    def reliability_kwargs(self, width: int) -> dict[str, float | None]:
        """Keyword arguments of :func:`v2g.masks.teacher_reliability` for teacher flows of a ``width``-wide frame
        (the pixel limits rescaled from the reference width)."""
        scale = self.flow_scale(width)
        return {
            "max_flow": self.max_flow_px / scale,
            "cycle_ratio": self.cycle_ratio,
            "min_confidence": self.min_confidence,
            "cycle_sigma_ratio": self.cycle_sigma,
            "magnitude_sigma": self.magnitude_sigma_px / scale,
        }

    def gate_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of :func:`v2g.reliability.trust_gates` (margin, window, edge tolerance and radius)."""
        return {
            "arbitration_margin": self.arbitration_margin,
            "arbitration_window": self.arbitration_window,
            "arbitration_relative_margin": self.arbitration_relative_margin,
            "edge_rtol": self.edge_rtol,
            "edge_radius": self.edge_radius,
        }

    def to_dict(self) -> dict[str, Any]:
        """Plain-dict form (JSON-friendly)."""
        out = asdict(self)
        out["strides"] = list(self.strides)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> V2GConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise :class:`ConfigError`."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"V2GConfig.from_dict: unknown keys {unknown}; known keys are {sorted(known)}.")
        data = dict(data)
        if "strides" in data:
            data["strides"] = tuple(data["strides"])
        return cls(**data)
