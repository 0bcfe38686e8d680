"""Tensorboard scalars of a run, beside ``log.jsonl``, through ``torch.utils.tensorboard`` (needs the ``tensorboard``
package, in the ``pipeline`` extra).

The event files go into the run folder itself (as graphdeco's trainer does), so ``tensorboard --logdir BENCH_OUT``
shows each run under its folder name. Tags:

- ``train/loss``, ``train/base_loss``, ``train/psnr``, ``train/gaussians``: every logged step (``loop.log_every``);
- ``v2g/raw_loss``, ``v2g/weight``, ``v2g/cap_scale``, ``v2g/term``, ``v2g/share``, ``v2g/valid_fraction``: V2G's
  information at the same steps (absent in a ``--no-v2g`` run);
- ``test/psnr``, ``test/ssim``, ``test/abs_rel``, ``test/coverage``: the held-out views at the evaluation points (the
  end of the initial phase, of each round, and of training).

On ``--resume`` the writer purges the events after the checkpoint's step, so a resumed run shows one curve.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from v2g.errors import MissingDependencyError

__all__ = ["TRAIN_KEYS", "V2G_KEYS", "ScalarLog"]

TRAIN_KEYS = ("loss", "base_loss", "psnr", "gaussians")
V2G_KEYS = ("raw_loss", "weight", "cap_scale", "term", "share", "valid_fraction")
_TEST_KEYS = {"psnr": "psnr", "ssim": "ssim", "depth_abs_rel": "abs_rel", "depth_coverage": "coverage"}


class ScalarLog:
    """Writes a run's scalars to tensorboard event files in ``out_dir`` (the writer opens on the first record).

    Args:
        out_dir: the run folder.
        purge_step: on resume, the step to continue from (later events of an earlier attempt are hidden).
    """

    def __init__(self, out_dir: str | Path, purge_step: int | None = None) -> None:
        self.out_dir = Path(out_dir)
        self.purge_step = purge_step
        self._writer: Any = None

    def _w(self) -> Any:
        if self._writer is None:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError as e:
                raise MissingDependencyError(
                    "ScalarLog: tensorboard logging needs the tensorboard package; install the pipeline extra "
                    "(pip install 'v2g[pipeline]') or run with tensorboard off."
                ) from e
            self._writer = SummaryWriter(str(self.out_dir), purge_step=self.purge_step, flush_secs=30)
        return self._writer

    def train(self, record: dict[str, Any]) -> None:
        """The scalars of one ``log.jsonl`` step record (``step``, the training keys, optional ``v2g`` dict)."""
        step = int(record["step"])
        w = self._w()
        for k in TRAIN_KEYS:
            if isinstance(record.get(k), (int, float)):
                w.add_scalar(f"train/{k}", float(record[k]), step)
        for k in V2G_KEYS:
            v = (record.get("v2g") or {}).get(k)
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                w.add_scalar(f"v2g/{k}", float(v), step)

    def test(self, step: int, metrics: dict[str, float]) -> None:
        """The held-out views' scores (keys of :func:`~.corefine.evaluate_views`) at ``step``."""
        w = self._w()
        for k, tag in _TEST_KEYS.items():
            if k in metrics:
                w.add_scalar(f"test/{tag}", float(metrics[k]), step)
        w.flush()

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
