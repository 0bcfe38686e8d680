"""The methods a bench compares, as short specs (restored by ``restorers.registry.DegradingRestorer``).

Spec grammar (``--methods``)::

    3dgs                                  3DGS on the real views only (no pseudo-views, no V2G)
    pseudo:RESTORER[+FAMILIES]            pseudo-views from RESTORER, no V2G
    v2g:RESTORER[+FAMILIES][@lam=L][@raw][@paper|@trust|@ungated][@FIELD=VALUE]...
                                          pseudo-views + V2G (lambda L; @raw: V2GConfig(reference_width=None);
                                          @paper / @trust / @ungated: V2GConfig.paper() / .trust() /
                                          .ungated(); @FIELD=VALUE: any other V2GConfig field, VALUE a
                                          number, true/false or none, e.g. @bidirectional=false;
                                          @dis_preset=NAME / @dis_min_width=N|none: the DIS teacher's
                                          preset and min_finest_width, e.g. @dis_min_width=512: at 2x
                                          (oracle-2x) the patches the default uses at 1x)

``RESTORER`` is any name :func:`~..restorers.registry.make_restorer` knows (``none``, ``classical``,
``oracle``, ``g2v``, ...). ``FAMILIES`` is a comma-separated list of :data:`~..restorers.degrade.FAMILIES` (or
``motion``, ``all``) applied at the bench's ``--degrade`` level after the restorer. Every method of a bench
shares the pipeline configuration, the seeds, the trajectories, the real/pseudo-view draws and the test views;
``3dgs`` trains the same number of steps without restoration rounds.

Oracle output is always labelled: :attr:`MethodSpec.oracle` is True and reports print "(oracle: ground truth,
an upper bound)" next to it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

from v2g.errors import ConfigError

from ..restorers.degrade import parse_families
from ..restorers.oracle import oracle_scale
from ..restorers.registry import DegradingRestorer  # the one restore-then-degrade; re-exported for the bench

__all__ = [
    "DEFAULT_METHODS",
    "TEACHER_OPTIONS",
    "V2G_PRESETS",
    "DegradingRestorer",
    "MethodSpec",
    "expand_methods",
    "parse_method",
    "teacher_kwargs",
]

V2G_PRESETS = ("paper", "trust", "ungated")
"""``@NAME`` options that start from the :class:`v2g.V2GConfig` classmethod of that name instead of the defaults."""

TEACHER_OPTIONS = {"dis_preset": "preset", "dis_min_width": "min_finest_width"}
"""``@NAME=VALUE`` options of a ``v2g:`` method that set a :class:`v2g.DISTeacher` argument (the value) instead of
a :class:`v2g.V2GConfig` field: the teacher of that run's V2G term and of its teacher diagnostics."""

DEFAULT_METHODS = ("3dgs", "pseudo:classical", "v2g:classical", "pseudo:oracle", "v2g:oracle")
"""The paper's comparison: training views alone, pseudo-views without and with V2G, classical and oracle."""


@dataclass(frozen=True)
class MethodSpec:
    """One compared method.

    Attributes:
        kind: ``"3dgs"``, ``"pseudo"`` or ``"v2g"``.
        restorer: restorer name (None for ``3dgs``).
        families: artefact families applied at the bench's degrade level (empty: clean restorer output).
        lambda_v2g: V2G weight (None: the core default, 0.014).
        raw_pixels: ``V2GConfig(reference_width=None)`` (no resolution normalisation of the flows).
        v2g_overrides: ``(field, value text)`` pairs for :class:`v2g.V2GConfig` (``("paper", "")`` = the paper
            preset), applied in order (:func:`~.runner.v2g_config`).
        teacher_overrides: ``(option, value text)`` pairs of :data:`TEACHER_OPTIONS` (:func:`teacher_kwargs`).
    """

    kind: str
    restorer: str | None = None
    families: tuple[str, ...] = ()
    lambda_v2g: float | None = None
    raw_pixels: bool = False
    v2g_overrides: tuple[tuple[str, str], ...] = ()
    teacher_overrides: tuple[tuple[str, str], ...] = ()

    @property
    def name(self) -> str:
        """The canonical spec string (also the folder and table name)."""
        if self.kind == "3dgs":
            return "3dgs"
        s = f"{self.kind}:{self.restorer}" + (f"+{','.join(self.families)}" if self.families else "")
        if self.lambda_v2g is not None:
            s += f"@lam={self.lambda_v2g:g}"
        s += "@raw" if self.raw_pixels else ""
        s += "".join(f"@{k}" + (f"={v}" if v else "") for k, v in self.v2g_overrides)
        return s + "".join(f"@{k}={v}" for k, v in self.teacher_overrides)

    @property
    def oracle(self) -> bool:
        return self.restorer is not None and oracle_scale(self.restorer) is not None

    @property
    def use_v2g(self) -> bool:
        return self.kind == "v2g"

    @property
    def label(self) -> str:
        """The name with the oracle label reports must carry."""
        return self.name + (" (oracle)" if self.oracle else "")

    def counterpart(self) -> MethodSpec | None:
        """The identical method without V2G (``pseudo:`` with the same restorer and families), or None."""
        if self.kind != "v2g":
            return None
        return MethodSpec("pseudo", self.restorer, self.families)


def parse_method(spec: str) -> MethodSpec:
    """Parse a method spec (see the module docstring).

    Raises:
        ConfigError: an unknown kind, a missing restorer, an unknown family, options on a non-V2G method or a
            malformed ``@lam=``.
    """
    text = spec.strip()
    if text == "3dgs":
        return MethodSpec("3dgs")
    head, *opts = text.split("@")
    kind, sep, rest = head.partition(":")
    if kind not in ("pseudo", "v2g") or not sep or not rest.split("+")[0]:
        raise ConfigError(
            f"--methods: cannot parse {spec!r}; expected '3dgs', 'pseudo:RESTORER[+FAMILIES]' or "
            "'v2g:RESTORER[+FAMILIES][@lam=L][@raw]' (e.g. v2g:oracle+texture@lam=0.028).",
            actual=spec,
        )
    restorer, _, fams = rest.partition("+")
    families = parse_families(fams) if fams else ()
    lam, raw, overrides, teacher = None, False, [], []
    for o in opts:
        if kind != "v2g":
            raise ConfigError(f"--methods: {spec!r}: @-options only apply to v2g: methods.", actual=spec)
        if o == "raw":
            raw = True
        elif o.startswith("lam="):
            try:
                lam = float(o[4:])
            except ValueError:
                raise ConfigError(
                    f"--methods: {spec!r}: expected @lam=<number>, got @{o}.", actual=spec
                ) from None
            if not lam >= 0:
                raise ConfigError(f"--methods: {spec!r}: expected lambda >= 0, got {lam}.", actual=spec)
        elif o in V2G_PRESETS:
            overrides.append((o, ""))
        elif "=" in o and o.split("=", 1)[0] in TEACHER_OPTIONS:
            key, value = o.split("=", 1)
            teacher = [(k, v) for k, v in teacher if k != key] + [(key, value)]
        elif "=" in o and o.split("=", 1)[0] in _v2g_fields():
            key, value = o.split("=", 1)
            overrides.append((key, value))
        else:
            raise ConfigError(
                f"--methods: {spec!r}: unknown option @{o} (known: @lam=L, @raw, @paper, @trust, @ungated, "
                f"@{'=, @'.join(TEACHER_OPTIONS)}=, @FIELD=VALUE with FIELD one of {sorted(_v2g_fields())}).",
                actual=spec,
            )
    out = MethodSpec(kind, restorer, families, lam, raw, tuple(overrides), tuple(teacher))
    teacher_kwargs(out)  # a bad teacher value fails here, before any run starts
    return out


def teacher_kwargs(spec: MethodSpec) -> dict[str, Any]:
    """The :class:`v2g.DISTeacher` arguments of ``spec``'s ``@dis_...`` options (empty: the default teacher).

    Raises:
        ConfigError: a value the teacher does not accept (an unknown preset, a width that is not a positive
            int or ``none``), naming the spec and the option.
    """
    from ..session import make_teacher, parse_min_width

    kw: dict[str, Any] = {}
    for key, text in spec.teacher_overrides:
        arg = TEACHER_OPTIONS[key]
        try:
            kw[arg] = parse_min_width(text) if arg == "min_finest_width" else text
            make_teacher(**{arg: kw[arg]})  # the teacher's own check, one option at a time to name it
        except ConfigError as e:
            raise ConfigError(f"--methods: {spec.name!r}: @{key}: {e}", actual=spec.name) from None
    return kw


def _v2g_fields() -> set[str]:
    from dataclasses import fields

    import v2g

    return {f.name for f in fields(v2g.V2GConfig)} - {"seed", "lambda_v2g", "reference_width"}


def expand_methods(
    methods: Sequence[str],
    *,
    families: Sequence[str] = (),
    family_restorer: str = "oracle",
    lambdas: Sequence[float] = (),
    lambda_families: str = "",
    lambda_restorer: str = "oracle",
) -> list[MethodSpec]:
    """The full method list of a bench, in order, without duplicates.

    Args:
        methods: explicit specs.
        families: for each family F, add ``pseudo:R+F`` and ``v2g:R+F`` (R = ``family_restorer``): V2G vs
            no-V2G per artefact family.
        family_restorer: the restorer the families are applied to.
        lambdas: for each L, add ``v2g:R2[+LF]@lam=L`` and ``...@lam=L@raw`` (with and without the core's
            resolution normalisation), and their no-V2G counterpart (R2 = ``lambda_restorer``, LF =
            ``lambda_families``).
        lambda_families: families of the lambda sweep (empty: clean).
        lambda_restorer: the restorer of the lambda sweep.

    Raises:
        ConfigError: a spec does not parse.
    """
    out = [parse_method(m) for m in methods]
    for f in families:
        fam = parse_families(f)
        out += [MethodSpec("pseudo", family_restorer, fam), MethodSpec("v2g", family_restorer, fam)]
    lf = parse_families(lambda_families) if lambda_families else ()
    if lambdas:
        out.append(MethodSpec("pseudo", lambda_restorer, lf))
    for lam in lambdas:
        base = MethodSpec("v2g", lambda_restorer, lf, float(lam))
        out += [base, replace(base, raw_pixels=True)]
    seen: dict[str, MethodSpec] = {}
    for m in out:
        seen.setdefault(m.name, m)
    return list(seen.values())
