"""Launch configurations of G2V training: the packaged accelerate/DeepSpeed files and their run-time values.

The DeepSpeed JSON ships inside the package (``configs/deepspeed_zero2.json``) and is found relative to it,
never to the working directory. Its batch, accumulation and clipping entries are ``"auto"``: the trainer fills
them from its own computed values (:func:`resolve_deepspeed_config`) so that no GPU count or batch size can be
silently overridden by a number written in the file.
"""

from __future__ import annotations

import copy
import json
import os
from pathlib import Path
from typing import Any

from v2g.errors import ConfigError

__all__ = ["AUTO_KEYS", "config_path", "resolve_deepspeed_config", "using_deepspeed"]

AUTO_KEYS = (
    "train_micro_batch_size_per_gpu",
    "gradient_accumulation_steps",
    "gradient_clipping",
    "train_batch_size",
)


def config_path(name: str) -> Path:
    """The absolute path of a packaged launch configuration (``accelerate_ddp.yaml``,
    ``accelerate_deepspeed_zero2.yaml``, ``deepspeed_zero2.json``).

    Raises:
        ConfigError: no such packaged file.
    """
    from . import configs

    p = Path(configs.__file__).parent / name
    if not p.is_file():
        known = sorted(q.name for q in p.parent.iterdir() if q.suffix in (".yaml", ".json"))
        raise ConfigError(f"config_path: no packaged configuration {name!r}; known: {known}.")
    return p


def using_deepspeed(flag: bool = False) -> bool:
    """True when ``--deepspeed`` was given or ``accelerate launch`` was configured for DeepSpeed."""
    return flag or os.environ.get("ACCELERATE_USE_DEEPSPEED", "false").lower() == "true"


def resolve_deepspeed_config(
    config: dict[str, Any] | str | Path,
    *,
    micro_batch: int,
    accumulation: int,
    world_size: int,
    max_grad_norm: float,
    mixed_precision: str,
) -> dict[str, Any]:
    """The DeepSpeed config with its ``"auto"`` entries set to the trainer's values.

    Args:
        config: a dict or a JSON file (the packaged ``deepspeed_zero2.json`` by default in the trainer).
        micro_batch: clips per GPU per forward.
        accumulation: micro-batches per optimiser step.
        world_size: ranks.
        max_grad_norm: the clipping norm (0 disables clipping).
        mixed_precision: ``"bf16"``, ``"fp16"`` or ``"no"``.

    Raises:
        ConfigError: an entry is a number that contradicts the trainer (write ``"auto"`` instead).
    """
    cfg = copy.deepcopy(config) if isinstance(config, dict) else json.loads(Path(config).read_text())
    want = {
        "train_micro_batch_size_per_gpu": int(micro_batch),
        "gradient_accumulation_steps": int(accumulation),
        "gradient_clipping": float(max_grad_norm),
        "train_batch_size": int(micro_batch * accumulation * world_size),
    }
    for k, v in want.items():
        have = cfg.get(k, "auto")
        if have != "auto" and float(have) != float(v):
            raise ConfigError(
                f"resolve_deepspeed_config: {k} is {have} in the DeepSpeed config but the trainer computed {v}; "
                'write "auto" there and set the value through the trainer\'s options.'
            )
        cfg[k] = v
    for prec, on in (("bf16", mixed_precision == "bf16"), ("fp16", mixed_precision == "fp16")):
        if cfg.get(prec, {}).get("enabled", "auto") == "auto":
            cfg.setdefault(prec, {})["enabled"] = on
    return cfg
