"""Where a ``train`` run's settings come from, and the checks that run before anything is written.

Every setting is resolved in layers, each overriding the one before (:func:`resolve_train`):

1. the ``cpu`` preset (:data:`~..config.PRESETS`, the dataclass defaults) and the options' own defaults;
2. with ``--resume``, the ``--out`` folder's saved ``config.json`` (so ``--resume`` alone continues the run);
3. ``--preset NAME``;
4. ``--config FILE`` (a run's ``config.json``, or any JSON with some of its ``pipeline``, ``run`` and ``v2g``
   sections);
5. ``--iterations N`` (rescales the schedule, unless it already has N steps);
6. the options given on the command line: the run's (``--data``, ``--views``, ``--restorer``, ``--downscale``...),
   ``--seed``, ``--no-v2g``, ``--v2g-target-depth`` and every ``--SECTION.FIELD`` (:mod:`.config_options`).

``--seed`` seeds the pipeline and, unless ``--v2g.seed`` is given, the regularizer's pair sampler.

``--resume`` of a run with a checkpoint continues it only with its saved settings: whatever the layers above change
(an option given with another value, a preset, a config file) is a :class:`~v2g.errors.ConfigError` naming each
differing setting, its saved and its new value, and where the new one came from. A folder that has a
``config.json`` but no checkpoint yet (killed before the first) starts anew: its settings are then only defaults.

Nothing here writes: files are read (``--config``, the saved ``config.json``), values are parsed and checked,
artefact families resolved, so a bad value leaves ``--out`` untouched.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from v2g import V2GConfig
from v2g.errors import ConfigError

from ..config import PRESETS, PipelineConfig
from ..runs import RunFolder
from ..session import families as parse_families
from ..session import make_teacher
from .config_options import PIPELINE_SECTIONS, coerce_value, given_options, option_for, parse_text

__all__ = [
    "MAX_DOWNSCALE",
    "MAX_SEED",
    "NO_WIDTH",
    "RUN_OPTIONS",
    "TrainPlan",
    "check_options",
    "cpu_budget_warning",
    "layered_pipeline",
    "parsed_fields",
    "read_config_file",
    "resolve_train",
]

#: The run options a ``config.json`` records and ``--config``/``--resume`` read back: ``{key: (flag, default)}``
#: (``downscale``'s default is the preset's).
RUN_OPTIONS: dict[str, tuple[str, Any]] = {
    "data": ("--data", None),
    "views": ("--views", 3),
    "restorer": ("--restorer", "classical"),
    "oracle": ("--oracle", None),
    "degrade": ("--degrade", 0.0),
    "families": ("--families", None),
    "downscale": ("--downscale", None),
    "device": ("--device", "cpu"),
    "depth_scale": ("--depth-scale", None),
    "dis_preset": ("--dis-preset", "medium"),
    "dis_min_width": ("--dis-min-width", 256),
}
#: ``--dis-min-width none`` as parsed (None would read as "not given"); resolved to None with the other layers.
NO_WIDTH = "none"
#: What else a ``run`` section holds (labels written by ``train`` and the bench; derived, never read back).
RUN_LABELS = ("seed", "no_v2g", "iterations", "train_names", "test_names", "method")
_RUN_TYPES: dict[str, tuple[type, ...]] = {
    "data": (str,),
    "views": (int,),
    "restorer": (str,),
    "oracle": (str, type(None)),
    "degrade": (int, float),
    "families": (list, type(None)),
    "downscale": (int, float),
    "device": (str,),
    "depth_scale": (int, float, type(None)),
    "dis_preset": (str,),
    "dis_min_width": (int, type(None)),
}
#: The CPU-budget limits :func:`cpu_budget_warning` names under ``--device cuda``: ``dotted path``.
CPU_LIMITS = ("densify.max_gaussians", "init.max_points", "loop.clip_frames")


#: ``--seed``: a 32-bit seed (the pipeline derives its generators' seeds from it).
MAX_SEED = 2**32 - 1
#: ``--downscale``: at most this factor (a larger one leaves too few pixels to train or evaluate on).
MAX_DOWNSCALE = 32.0


def check_options(args: argparse.Namespace) -> None:
    """The ranges of the train (and demo) options, checked before anything is read or written.

    Raises:
        ConfigError: naming the option, its range and the value.
    """

    def bad(option: str, expected: str, value: object) -> ConfigError:
        return ConfigError(f"{option}: expected {expected}, got {value}.", expected=expected, actual=value)

    # None: not given (the demo checks its own options; train checks the values its layers resolved)
    degrade, downscale, seed, views = (
        getattr(args, k, None) for k in ("degrade", "downscale", "seed", "views")
    )
    if degrade is not None and (not math.isfinite(degrade) or not 0.0 <= degrade <= 1.0):
        raise bad("--degrade", "a level in [0, 1] (0 = none .. 1 = strong)", degrade)
    if downscale is not None and (not math.isfinite(downscale) or not 1.0 <= downscale <= MAX_DOWNSCALE):
        raise bad("--downscale", f"a factor in [1, {MAX_DOWNSCALE:g}]", downscale)
    if seed is not None and not 0 <= seed <= MAX_SEED:
        raise bad("--seed", f"an integer in [0, 2**32 - 1 = {MAX_SEED}]", seed)
    if views is not None and views < 1:
        raise bad("--views", "at least 1 training view", views)
    if getattr(args, "threads", None) is not None and args.threads < 1:
        raise bad("--threads", "at least 1 thread", args.threads)
    if getattr(args, "iterations", None) is not None and args.iterations < 1:
        raise bad("--iterations", "at least 1 step", args.iterations)
    # the teacher's own checks (its preset names; a width >= 1, or None: not given, or given as none)
    for option, key, arg in (
        ("--dis-preset", "dis_preset", "preset"),
        ("--dis-min-width", "dis_min_width", "min_finest_width"),
    ):
        value = getattr(args, key, None)
        if value is None:
            continue
        try:
            make_teacher(**{arg: value})
        except ConfigError as e:
            raise ConfigError(f"{option}: {e}", expected=e.expected, actual=value) from None


@dataclass
class TrainPlan:
    """A ``train`` run's resolved settings (nothing written yet).

    Attributes:
        options: the parsed arguments with every run option filled in from its layers (``views``, ``data`` ...),
            ``seed`` and ``no_v2g`` from the pipeline config.
        cfg: the pipeline config (validated).
        v2g: the regularizer's config.
        families: ``--families`` as the degrade module takes it.
        saved: the ``--out`` folder's ``config.json`` when ``--resume`` found one, else None.
        resume: ``--resume`` of a folder with a checkpoint (the run continues; the saved settings held).
        sources: ``{setting: where its value came from}`` (``densify.max_gaussians``, ``v2g.seed``, ``views`` ...).
    """

    options: argparse.Namespace
    cfg: PipelineConfig
    v2g: V2GConfig
    families: str | tuple[str, ...]
    saved: dict[str, Any] | None
    resume: bool
    sources: dict[str, str] = field(default_factory=dict)

    def run_settings(self, train_names: list[str], test_names: list[str]) -> dict[str, Any]:
        """The ``run`` section of ``config.json``: the saved one when resuming, else the resolved options."""
        if self.resume and self.saved is not None:
            return dict(self.saved["run"])
        o = self.options
        settings: dict[str, Any] = {k: getattr(o, k) for k in RUN_OPTIONS if k != "depth_scale"}
        settings.update(
            seed=self.cfg.seed, no_v2g=not self.cfg.loop.use_v2g, iterations=self.cfg.total_iterations
        )
        if o.depth_scale is not None:  # recorded only when given, as before
            settings["depth_scale"] = o.depth_scale
        settings["train_names"], settings["test_names"] = train_names, test_names
        return settings


def _leaves(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_leaves(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _json(obj: Any) -> Any:
    return json.loads(json.dumps(obj))


def read_config_file(path: str | Path, *, label: str | None = None) -> dict[str, Any]:
    """Read and check a ``config.json`` (or a JSON with some of its ``pipeline``, ``run``, ``v2g`` sections).

    Values are type-checked against their fields (JSON lists become tuples); ranges are checked once every layer is
    applied.

    Args:
        path: the file.
        label: how messages name it (default ``--config PATH``).

    Returns:
        ``{"pipeline": {...}, "run": {...}, "v2g": {...} or None}`` with the sections the file has.

    Raises:
        ConfigError: no such file, not JSON, an unknown section or key (naming it), a value of the wrong type.
    """
    label = label or f"--config {path}"
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{label}: no such file; pass a run's config.json.", actual=str(p))
    try:
        data = json.loads(p.read_text())
    except (ValueError, UnicodeDecodeError) as e:
        raise ConfigError(f"{label}: not a JSON file ({e}).", actual=str(p)) from None
    if not isinstance(data, dict):
        raise ConfigError(f"{label}: expected a JSON object with 'pipeline', 'run' or 'v2g', got {data!r}.")
    unknown = sorted(set(data) - {"pipeline", "run", "v2g"})
    if unknown:
        raise ConfigError(
            f"{label}: unknown key(s) {unknown}; known: ['pipeline', 'run', 'v2g'].",
            expected=["pipeline", "run", "v2g"],
            actual=unknown,
        )
    out: dict[str, Any] = {}
    if "pipeline" in data:
        out["pipeline"] = _check_pipeline(data["pipeline"], label)
    if "run" in data:
        out["run"] = _check_run(data["run"], label)
    if "v2g" in data:
        out["v2g"] = None if data["v2g"] is None else _check_section(data["v2g"], "v2g", label)
    return out


def _unknown(keys: Any, known: Any, where: str, label: str) -> None:
    unknown = sorted(set(keys) - set(known))
    if unknown:
        raise ConfigError(
            f"{label}: unknown key(s) {unknown} in {where}; known: {sorted(known)}.",
            expected=sorted(known),
            actual=unknown,
        )


def _check_section(values: Any, section: str, label: str) -> dict[str, Any]:
    if not isinstance(values, dict):
        raise ConfigError(f"{label}: expected {section!r} to be an object of its fields, got {values!r}.")
    cls = PIPELINE_SECTIONS.get(section, V2GConfig)
    _unknown(values, [f.name for f in dataclasses.fields(cls)], repr(section), label)
    return {k: coerce_value(option_for(f"{section}.{k}"), v, label) for k, v in values.items()}


def _check_pipeline(values: Any, label: str) -> dict[str, Any]:
    if not isinstance(values, dict):
        raise ConfigError(f"{label}: expected 'pipeline' to be an object, got {values!r}.")
    _unknown(values, ["seed", *PIPELINE_SECTIONS], "'pipeline'", label)
    out: dict[str, Any] = {}
    for key, value in values.items():
        if key == "seed":
            if not isinstance(value, int) or isinstance(value, bool):
                raise ConfigError(f"{label}: expected pipeline.seed to be an integer, got {value!r}.")
            out[key] = value
        else:
            out[key] = _check_section(value, key, label)
    return out


def _check_run(values: Any, label: str) -> dict[str, Any]:
    if not isinstance(values, dict):
        raise ConfigError(f"{label}: expected 'run' to be an object, got {values!r}.")
    _unknown(values, [*RUN_OPTIONS, *RUN_LABELS], "'run'", label)
    for key, value in values.items():
        types = _RUN_TYPES.get(key)
        if types is not None and (not isinstance(value, types) or isinstance(value, bool)):
            raise ConfigError(
                f"{label}: expected run.{key} to be {' or '.join(t.__name__ for t in types)}, got {value!r} "
                f"(its option: {RUN_OPTIONS[key][0]}).",
                actual=value,
            )
    return {k: v for k, v in values.items() if k in RUN_OPTIONS}


def _merge(base: dict[str, Any], layer: dict[str, Any], label: str, sources: dict[str, str]) -> None:
    """Deep-merge ``layer`` into ``base``, noting ``label`` as the source of every leaf it sets."""
    for k, v in layer.items():
        if isinstance(v, dict) and isinstance(base.get(k), dict):
            sub: dict[str, str] = {}
            _merge(base[k], v, label, sub)
            sources.update({f"{k}.{s}": lab for s, lab in sub.items()})
        else:
            base[k] = v
            sources[k] = label


def _fail(name: str, value: Any, expected: str, sources: dict[str, str]) -> ConfigError:
    """A range error naming the option when it was given, else the value's source and the option that sets it."""
    flag = "--seed" if name == "seed" else option_for(name).flag
    source = sources.get(name, "the default")
    if source.startswith("--") and not source.startswith(("--config", "--preset", "--iterations")):
        return ConfigError(f"{source}: expected {expected}, got {value!r}.", expected=expected, actual=value)
    return ConfigError(
        f"{source}: expected {name} {expected}, got {value!r}; set it with {flag}.",
        expected=expected,
        actual=value,
    )


def layered_pipeline(
    layers: list[tuple[str, dict[str, Any]]],
    *,
    iterations: int | None,
    given: dict[str, Any],
) -> tuple[PipelineConfig, dict[str, str]]:
    """The pipeline config of the layers, then ``--iterations``, then the given options (the precedence above).

    Args:
        layers: ``[(label, pipeline dict)]``, lowest first (``to_dict`` form, possibly partial).
        iterations: ``--iterations`` (None: not given).
        given: ``{dotted path or "seed": value}`` already parsed, applied last.

    Returns:
        ``(config, sources)``: the validated config and where each field's value came from.

    Raises:
        ConfigError: a value out of its range, naming the option or the file it came from.
    """
    merged = PipelineConfig.cpu().to_dict()
    sources = {k: "the cpu preset" for k in _leaves(merged)}
    for label, layer in layers:
        _merge(merged, _json(layer), label, sources)
    cfg = PipelineConfig.from_dict(merged, validate=False)
    bad = cfg.invalid_field()
    if bad is not None:
        raise _fail(*bad, sources)
    if iterations is not None:
        if iterations != cfg.total_iterations:
            before = _leaves(cfg.to_dict())
            cfg.set_total_iterations(iterations)
            for k, v in _leaves(cfg.to_dict()).items():
                if v != before[k]:
                    sources[k] = f"--iterations {iterations}"
        for k in (
            "loop.iterations_initial",
            "loop.iterations_per_round",
        ):  # the length is chosen, even if kept
            sources[k] = f"--iterations {iterations}"
    for path, (value, label) in given.items():
        if path == "seed":
            cfg.seed = value
        else:
            section, name = path.split(".", 1)
            setattr(getattr(cfg, section), name, value)
        sources[path] = label
    bad = cfg.invalid_field()
    if bad is not None:
        raise _fail(*bad, sources)
    return cfg, sources


def parsed_fields(args: argparse.Namespace) -> tuple[dict[str, Any], dict[str, Any]]:
    """The parsed ``--SECTION.FIELD`` options and the old flags that set fields: ``({path: (value, flag)})`` for the
    pipeline and for V2G.

    Raises:
        ConfigError: a value that does not parse, or an old flag and a field option that disagree.
    """
    pipe: dict[str, Any] = {}
    v2g: dict[str, Any] = {}
    for path, raw in given_options(args).items():
        opt = option_for(path)
        (v2g if opt.section == "v2g" else pipe)[path] = (parse_text(opt, raw), opt.flag)
    old = {
        "seed": getattr(args, "seed", None),
        "loop.use_v2g": False if getattr(args, "no_v2g", None) else None,
        "loop.v2g_target_depth": getattr(args, "v2g_target_depth", None),
    }
    flags = {"seed": "--seed", "loop.use_v2g": "--no-v2g", "loop.v2g_target_depth": "--v2g-target-depth"}
    for path, value in old.items():
        if value is None:
            continue
        if path in pipe and pipe[path][0] != value:
            raise ConfigError(
                f"{flags[path]} and {pipe[path][1]}: they set {path} to {value!r} and {pipe[path][0]!r}; give one.",
                actual=[value, pipe[path][0]],
            )
        pipe[path] = (value, flags[path])
    return pipe, v2g


def _v2g_config(
    layers: list[tuple[str, dict[str, Any] | None]],
    seed: int,
    seed_given: bool,
    given: dict[str, Any],
    sources: dict[str, str],
) -> V2GConfig:
    """The regularizer's config: defaults with the pipeline's seed < the layers < ``--seed`` < ``--v2g.*``."""
    merged = V2GConfig(seed=seed).to_dict()
    src = {f"v2g.{k}": "the default" for k in merged}
    src["v2g.seed"] = "the pipeline seed"
    for label, layer in layers:
        if layer:
            merged.update(_json(layer))
            src.update({f"v2g.{k}": label for k in layer})
    if seed_given:
        merged["seed"], src["v2g.seed"] = seed, "--seed"
    for path, (value, flag) in given.items():
        merged[path.split(".", 1)[1]] = value
        src[path] = flag
    sources.update(src)
    if isinstance(merged.get("strides"), list):
        merged["strides"] = tuple(merged["strides"])
    try:
        return V2GConfig(**merged)
    except ConfigError as e:
        # V2GConfig names the field; add where its value came from and the option that sets it
        names = [k for k in merged if f" {k} " in f" {e} ".replace(",", " ")]
        name = max(names, key=len) if names else None
        if name is None:
            raise
        where, flag = src[f"v2g.{name}"], option_for(f"v2g.{name}").flag
        hint = "." if where == flag else f"; set it with {flag}."
        raise ConfigError(
            f"{where}: {str(e).rstrip('.')}{hint}", expected=e.expected, actual=e.actual
        ) from None


def cpu_budget_warning(plan: TrainPlan) -> str | None:
    """The warning ``--device cuda`` gives while CPU-budget limits, not set on the command line, are in force.

    Returns:
        The message, or None (another device, or every limit changed).
    """
    o = plan.options
    if o.device != "cuda":
        return None
    cpu = PipelineConfig.cpu()
    given = lambda src: src.startswith("--") and not src.startswith(("--config", "--preset"))
    held = []
    for path in CPU_LIMITS:
        section, name = path.split(".")
        value = getattr(getattr(plan.cfg, section), name)
        if value == getattr(getattr(cpu, section), name) and not given(plan.sources.get(path, "")):
            held.append(f"{path} {value} ({option_for(path).flag})")
    if plan.cfg.total_iterations == cpu.total_iterations and not given(
        plan.sources.get("loop.iterations_initial", "")
    ):
        held.append(f"the CPU schedule of {cpu.total_iterations} steps (--iterations)")
    if o.downscale == PRESETS["cpu"].downscale and not given(plan.sources.get("downscale", "")):
        held.append(f"downscale {o.downscale:g} (--downscale)")
    if not held:
        return None
    return (
        "--device cuda with CPU-budget limits still in force: "
        + ", ".join(held)
        + "; pass --preset paper for the paper's GPU settings, or set those options."
    )


def resolve_train(args: argparse.Namespace) -> TrainPlan:
    """Resolve a ``train`` command's settings by the precedence of the module docstring; writes nothing.

    Raises:
        ConfigError: a value that does not parse or is out of its range, an unknown key in a config file, an
            unknown artefact family, no ``--data`` from any layer, or (``--resume`` of a run with a checkpoint) a
            setting that differs from the saved one.
    """
    out = getattr(args, "out", None)
    folder = RunFolder(Path(out)) if out is not None else None
    saved = saved_raw = None
    if getattr(args, "resume", False) and folder is not None and folder.config_path.is_file():
        saved = read_config_file(folder.config_path, label=f"--resume: {folder.config_path}")
        saved_raw = folder.read_config()
    resume = bool(getattr(args, "resume", False)) and folder is not None and folder.checkpoint_path.is_file()
    preset_name = getattr(args, "preset", None)
    preset = PRESETS[preset_name] if preset_name else None
    config_path = getattr(args, "config", None)
    file = read_config_file(config_path) if config_path else None
    saved_label = f"the saved {folder.config_path}" if folder is not None else ""
    file_label = f"--config {config_path}"

    # run options
    run: dict[str, Any] = {k: d for k, (_, d) in RUN_OPTIONS.items()}
    run["downscale"] = PRESETS["cpu"].downscale
    run_src = {k: "the default" for k in run}
    run_layers: list[tuple[str, dict[str, Any]]] = []
    if saved is not None:
        run_layers.append((saved_label, saved.get("run", {})))
    if preset is not None:
        run_layers.append((f"--preset {preset.name}", {"downscale": preset.downscale}))
    if file is not None:
        run_layers.append((file_label, file.get("run", {})))
    explicit = {k: getattr(args, k) for k in RUN_OPTIONS if getattr(args, k, None) is not None}
    run_layers.append(("", explicit))
    for label, layer in run_layers:
        for k, v in layer.items():
            run[k], run_src[k] = v, label or RUN_OPTIONS[k][0]
    if run["dis_min_width"] == NO_WIDTH:  # given as --dis-min-width none
        run["dis_min_width"] = None

    # the pipeline and the regularizer
    layers: list[tuple[str, dict[str, Any]]] = []
    if saved is not None and "pipeline" in saved:
        layers.append((saved_label, saved["pipeline"]))
    if preset is not None:
        layers.append((f"--preset {preset.name}", preset.make().to_dict()))
    if file is not None and "pipeline" in file:
        layers.append((file_label, file["pipeline"]))
    pipe_given, v2g_given = parsed_fields(args)
    iterations = getattr(args, "iterations", None)
    opts = argparse.Namespace(**vars(args))
    for k, v in run.items():
        setattr(opts, k, v)
    opts.seed = pipe_given.get("seed", (0, ""))[0]
    _check_run_options(opts, run_src)  # ranges of the run options, --seed and --iterations
    cfg, sources = layered_pipeline(layers, iterations=iterations, given=pipe_given)
    sources.update(run_src)
    if "seed" not in pipe_given:  # a seed read from a file gets the range check of --seed too
        opts.seed = cfg.seed
        _check_run_options(opts, {**run_src, "seed": sources["seed"]})
    v2g_layers: list[tuple[str, dict[str, Any] | None]] = []
    if saved is not None:
        v2g_layers.append((saved_label, saved.get("v2g")))
    if file is not None:
        v2g_layers.append((file_label, file.get("v2g")))
    vcfg = _v2g_config(v2g_layers, cfg.seed, "seed" in pipe_given, v2g_given, sources)
    opts.seed, opts.no_v2g = cfg.seed, not cfg.loop.use_v2g
    if opts.data is None:
        raise ConfigError(
            "--data: the scene folder (or a generated scene's name) is required; --resume and --config take it "
            "from the run's config.json.",
            expected="--data DIR",
        )
    try:
        fam = parse_families(opts.families)
    except ConfigError as e:
        raise ConfigError(f"{run_src['families']}: {e}", expected=e.expected, actual=e.actual) from None
    plan = TrainPlan(opts, cfg, vcfg, fam, saved_raw, resume, sources)
    if resume and saved_raw is not None:
        _check_resume(plan, saved_raw, folder)
    message = cpu_budget_warning(plan)
    if message is not None:
        warnings.warn(message, UserWarning, stacklevel=2)
    return plan


def _check_run_options(opts: argparse.Namespace, run_src: dict[str, str]) -> None:
    """:func:`check_options`, naming the file a bad value came from when it was not given as an option."""
    try:
        check_options(opts)
    except ConfigError as e:
        flag = str(e).split(":", 1)[0]
        flags = {f: k for k, (f, _) in RUN_OPTIONS.items()} | {"--seed": "seed"}
        key = flags.get(flag)
        if key is None or run_src.get(key, flag) in (flag, "the default"):
            raise
        raise ConfigError(f"{run_src[key]}: {e}", expected=e.expected, actual=e.actual) from None


def _check_resume(plan: TrainPlan, saved: dict[str, Any], folder: Any) -> None:
    """``--resume`` continues only with the saved settings: name every one that the command changes."""
    diffs = []
    old_run = saved.get("run", {})
    for key in RUN_OPTIONS:
        new = _json(getattr(plan.options, key))
        old = old_run.get(key, RUN_OPTIONS[key][1])
        if key == "families" and not old and not new:
            continue
        if new != old:
            diffs.append((key, old, new))
    for name, now, before in (
        ("", plan.cfg.to_dict(), saved.get("pipeline")),
        ("v2g.", plan.v2g.to_dict(), saved.get("v2g")),
    ):
        if before is None:
            continue
        now_l, before_l = _leaves(_json(now), name), _leaves(before, name)
        for key in sorted(set(now_l) | set(before_l)):
            if now_l.get(key) != before_l.get(key):
                diffs.append((key, before_l.get(key, "(none)"), now_l.get(key, "(none)")))
    if diffs:
        shown = "; ".join(
            f"{k}: saved {old!r}, now {new!r} (from {plan.sources.get(k, 'the default')})"
            for k, old, new in diffs
        )
        raise ConfigError(
            f"--resume: {folder.config_path} was written with other settings ({shown}); resume with the same "
            "options (or none: --resume alone uses the saved ones) or start a new --out folder.",
            expected={k: old for k, old, _ in diffs},
            actual={k: new for k, _, new in diffs},
        )
