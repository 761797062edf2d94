"""What a training run reports: ``<run_dir>/metrics.jsonl``, log lines and the progress bar.

``metrics.jsonl`` (rank 0) has one JSON object a line: ``{'type': 'train', 'step', 'epoch',
'loss' (mean over the steps since the last line), 'lr', 'samples_per_s' (all ranks),
'elapsed_s'}`` every ``train.log_every`` steps and ``{'type': 'val', ...}`` per validation
(:func:`~bevrender_ros.training.validate.validation_entry`).
"""

from __future__ import annotations

import json
import sys
import time
from typing import Any

from tqdm import tqdm

from bevrender_ros.training.run_setup import TrainingRun


class RunLog:
    """The metrics file, the log lines and the tqdm bar of one run (quiet on ranks > 0)."""

    def __init__(self, run: TrainingRun, progress: bool) -> None:
        self.run = run
        self.progress = progress
        self.metrics_file = run.run_dir / 'metrics.jsonl'
        self.bar = tqdm(total=run.max_steps, initial=run.step, desc='train', unit='step',
                        disable=not (run.main and progress),
                        mininterval=1.0 if sys.stderr.isatty() else 60.0, dynamic_ncols=True)
        self._loss, self._n, self._t = 0.0, 0, time.perf_counter()

    def write(self, entry: dict[str, Any]) -> None:
        """Append one line to ``metrics.jsonl`` (rank 0 only)."""
        if self.run.main:
            with self.metrics_file.open('a') as f:
                f.write(json.dumps(entry) + '\n')

    def train_step(self, loss: float, epoch: int, now: float, elapsed_s: float) -> None:
        """After step ``run.step``: its loss, epoch, ``time.perf_counter()`` at its end and
        the training time so far (s); a metrics + log line every ``train.log_every`` steps."""
        run = self.run
        self._loss += loss
        self._n += 1
        if run.step % int(run.cfg['train']['log_every']) == 0 or run.step == run.max_steps:
            sps = self._n * run.batch_size * run.world / max(1e-9, now - self._t)
            mean = self._loss / max(1, self._n)
            lr = run.scheduler.get_last_lr()[0]
            self.bar.set_postfix(loss=f'{mean:.4f}', samples_s=f'{sps:.2f}', lr=f'{lr:.2e}')
            self.write({'type': 'train', 'step': run.step, 'epoch': epoch, 'loss': mean,
                        'lr': lr, 'samples_per_s': sps, 'elapsed_s': round(elapsed_s, 1)})
            if not sys.stderr.isatty() or not self.progress:
                run.say(f'step {run.step} epoch {epoch} loss {mean:.4f} lr {lr:.2e} '
                        f'{sps:.2f} samples/s')
            self._loss, self._n, self._t = 0.0, 0, time.perf_counter()
        self.bar.update(1)

    def validation(self, entry: dict[str, Any]) -> None:
        """A validation entry: to ``metrics.jsonl`` and as a log line."""
        self.write({'type': 'val', **entry})
        ncc = entry.get('ncc', {})
        self.run.say(f'[val] step {entry["step"]}: loss {entry["val_loss"]:.4f}, NCC match '
                     f'{100 * ncc.get("match_rate", float("nan")):.1f} %, mean '
                     f'{ncc.get("mean_m", float("nan")):.1f} m, median '
                     f'{ncc.get("median_m", float("nan")):.1f} m ({entry["val_s"]} s)')

    def close(self) -> None:
        """Close the progress bar."""
        self.bar.close()
