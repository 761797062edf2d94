"""The arguments of ``bevrender train`` and of the torchrun entry point, in one place.

Shared by :mod:`bevrender_ros.training.cli` (``bevrender train``) and
:mod:`bevrender_ros.training.train` (``python -m bevrender_ros.training.train``, what torchrun
launches). No torch import here, so that ``bevrender --help`` stays fast.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_train_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments shared by ``bevrender train`` and the torchrun entry point (no torch import)."""
    p.add_argument('--config', type=Path, help='training config YAML (default: built-in)')
    p.add_argument('--set', dest='overrides', action='append', default=[], metavar='KEY=VALUE',
                   help='override a config value, e.g. --set train.lr=5e-4 (repeatable)')
    p.add_argument('--run-dir', help='output folder (= --set run_dir=...)')
    p.add_argument('--max-steps', type=int, help='= --set train.max_steps=N')
    p.add_argument('--max-minutes', type=float, help='= --set train.max_minutes=M')
    p.add_argument('--resume', nargs='?', const='auto',
                   help='resume from CKPT, or from <run_dir>/last.pt when given without a path')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')


def config_overrides(args: argparse.Namespace) -> list[str]:
    """The ``KEY=VALUE`` overrides of the arguments: ``--set`` ones, then the shorthands."""
    overrides = list(args.overrides)
    if args.run_dir:
        overrides.append(f'run_dir={args.run_dir}')
    if args.max_steps is not None:
        overrides.append(f'train.max_steps={args.max_steps}')
    if args.max_minutes is not None:
        overrides.append(f'train.max_minutes={args.max_minutes}')
    return overrides
