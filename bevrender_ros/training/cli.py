"""``bevrender train``, ``export`` and ``card`` (registered by :func:`register`)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import sys
from typing import Any

from bevrender_ros.training.args import add_train_arguments


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``train``, ``export`` and ``card`` subcommands."""
    p = sub.add_parser(
        'train', help='train the BEVRender network on recordings + an aerial map',
        description='Train from rosbag2 recordings (or simulated worlds, generated when '
                    'missing) and their georeferenced maps. Labels are heading-up map crops at '
                    'the ground-truth pose; validation reports the NCC position error and match '
                    'rate on held-out sequences. For several CPU processes: torchrun '
                    '--nproc-per-node N -m bevrender_ros.training.train --config ...',
        epilog='example: bevrender train --config config/train.yaml --set train.lr=5e-4')
    add_train_arguments(p)
    p.set_defaults(func=run_train)

    e = sub.add_parser(
        'export', help='export a training checkpoint as a TorchScript model with metadata',
        description='Write the TorchScript model the node loads, with metadata.json (BEV '
                    'geometry, camera calibration, input normalisation, training summary, git '
                    'revision).')
    e.add_argument('--checkpoint', type=Path, required=True, help='checkpoint (best.pt/last.pt)')
    e.add_argument('--out', type=Path, required=True, help='output model, e.g. models/NAME.pt')
    e.add_argument('--card', action='store_true',
                   help='also write the model card NAME.md next to the model')
    e.add_argument('--eval-json', type=Path, action='append', default=[],
                   help='`bevrender evaluate --json` output to include in the card (repeat: '
                        'one table each, with its settings)')
    e.add_argument('--command', help='the command that produced the checkpoint (for the card)')
    e.set_defaults(func=run_export)

    c = sub.add_parser(
        'card', help="(re)write an exported model's card from its metadata",
        description='Write the model card NAME.md next to an exported model from the metadata '
                    'inside it (training data, steps, wall time, hardware, validation curve) '
                    'and, when given, a `bevrender evaluate --json` result: for a new '
                    'evaluation of a shipped model whose checkpoint is not at hand. Notes below '
                    "the card's marker line are kept.",
        epilog='example: bevrender card --model models/bevrender_offroad.pt --eval-json '
               'bench/results/evaluate-offroad-11-14.json --command "make model"')
    c.add_argument('--model', type=Path, required=True, help='exported model (models/NAME.pt)')
    c.add_argument('--eval-json', type=Path, action='append', default=[],
                   help='`bevrender evaluate --json` output to include in the card (repeat: '
                        'one table each, with its settings)')
    c.add_argument('--command', help='the command that reproduces the model (for the card)')
    c.set_defaults(func=run_card)


def run_train(args: argparse.Namespace) -> int:
    """``bevrender train``: torch is imported only now."""
    from bevrender_ros.training.train import run_train as _run
    return _run(args)


def training_summary(ckpt: dict[str, Any], checkpoint: Path) -> dict[str, Any]:
    """What the model card and the metadata say about the training run."""
    hist = ckpt.get('history', [])
    last = hist[-1] if hist else {}
    return {
        'checkpoint': str(checkpoint), 'steps': int(ckpt['step']),
        'history': [_without_sequences(e) for e in hist],
        'wall_time_s': round(float(ckpt['elapsed_s']), 1),
        'batch_size': ckpt['config']['train']['batch_size'],
        'world_size': ckpt.get('world_size', 1),
        'optimizer': {k: ckpt['config']['train'][k] for k in
                      ('lr', 'min_lr', 'weight_decay', 'warmup_steps', 'schedule', 'grad_clip',
                       'loss')},
        'data': ckpt.get('data', {}), 'hardware': ckpt.get('hardware', {}),
        'final_validation': {'val_loss': last.get('val_loss'),
                             'ncc': _without_sequences(last).get('ncc', {})},
    }


def _without_sequences(entry: dict[str, Any]) -> dict[str, Any]:
    """A validation history entry without the per-sequence detail of its NCC result."""
    out = dict(entry)
    if isinstance(out.get('ncc'), dict):
        out['ncc'] = {k: v for k, v in out['ncc'].items() if k != 'sequences'}
    return out


def run_export(args: argparse.Namespace) -> int:
    """Export; returns the exit code."""
    from bevrender_ros.model.export import export_torchscript
    from bevrender_ros.training.checkpoints import load_checkpoint, model_from_checkpoint
    try:
        ckpt = load_checkpoint(args.checkpoint)
    except (FileNotFoundError, ValueError, RuntimeError) as exc:
        print(f'bevrender export: {exc}', file=sys.stderr)
        return 2
    net = model_from_checkpoint(ckpt).eval()
    summary = training_summary(ckpt, args.checkpoint)
    meta = export_torchscript(net, args.out, {'training': summary})
    size_mb = args.out.stat().st_size / 1e6
    print(f'wrote {args.out} ({size_mb:.1f} MB, {meta["parameters"]} parameters, '
          f'step {summary["steps"]}, git {meta["git_revision"]})')
    return _write_card(args.out, meta, args.eval_json, args.command) if args.card else 0


def run_card(args: argparse.Namespace) -> int:
    """``bevrender card``: the card of an exported model; returns the exit code."""
    from bevrender_ros.errors import BevrenderError
    from bevrender_ros.model.export import load_exported
    try:
        _module, meta = load_exported(args.model)
    except BevrenderError as exc:
        print(f'bevrender card: {exc}', file=sys.stderr)
        return 2
    return _write_card(args.model, meta, args.eval_json, args.command)


def _write_card(model: Path, meta: dict[str, Any], eval_jsons: list[Path],
                command: str | None) -> int:
    from bevrender_ros.training.card import write_card
    evaluations = []
    for eval_json in eval_jsons:
        try:
            evaluations.append(json.loads(eval_json.read_text()))
        except (OSError, ValueError) as exc:
            print(f'bevrender: --eval-json {eval_json}: not a readable evaluation JSON ({exc})',
                  file=sys.stderr)
            return 2
    card = model.with_suffix('.md')
    write_card(card, model, meta, evaluations, command)
    print(f'wrote {card}')
    return 0
