"""CPU cost of one training step of the BEVRender network, by stage, and samples/s.

One step of ``bevrender train`` (batch B of windows of T = history + 1 frames, paper model, 3
views of 224 x 224), in both supervision modes of ``sample.supervise``:

* ``last`` (the paper): T - 1 history steps under ``no_grad``, the current step, one render;
* ``all`` (the shipped stage 2): every step with gradients (state detached between frames)
  and a render after each, T supervised renders per window
  (:class:`~bevrender_ros.training.model_setup.EveryFrameRenders`).

Stages: loading the batch (from a world's dataset cache with ``--world``, else random data of
the same shape), the fused photometric augmentation + normalisation, forward (steps + renders),
loss (L1 + 0.2 x gray NCC), backward, clipping + AdamW. Configurations (threads x mode) are
timed round-robin so that load from other processes hits them alike. Reported per
configuration: windows/s and supervised renders/s (one process; ``torchrun`` with 2 ranks of 1
thread each runs two of these side by side).

    python bench/bench_training.py [--batch 4] [--repeats 5] [--threads 1 2]
        [--modes last all] [--world .cache/worlds/offroad-101] [--json OUT]

JSON (command, git revision, CPU, date) goes to ``bench/results/training-<date>.json`` unless
``--json`` is given.
"""

from __future__ import annotations

import argparse
import datetime
import json
from pathlib import Path
import statistics
import time
from typing import Any, Iterator

import torch

from bevrender_ros.geometry import BevGeometry
from bevrender_ros.model import BevRenderConfig, BevRenderNet
from bevrender_ros.model.rig import trinocular_rig
from bevrender_ros.provenance import provenance
from bevrender_ros.training.augment import augment_normalized
from bevrender_ros.training.model_setup import EveryFrameRenders
from bevrender_ros.training.step import collate
from bevrender_ros.training.validate import masked_loss

ROOT = Path(__file__).resolve().parents[1]
STAGES = ('data', 'augment', 'forward', 'loss', 'backward', 'optimizer')


def _batches(args: argparse.Namespace, geometry: BevGeometry) -> Iterator[dict[str, Any]]:
    """Yield batches with every frame's label: from a cached world, or random ones."""
    t = args.history + 1
    if args.world:
        from bevrender_ros.training.cache import build_cache, SequenceSource
        from bevrender_ros.training.dataset import SampleConfig, split_frames, TRAIN, \
            WindowDataset
        cache = build_cache(SequenceSource.from_world(args.world), geometry, (224, 224))
        role, seg = split_frames(cache)
        ds = WindowDataset([cache], [role], [seg], TRAIN,
                           SampleConfig(history=args.history, supervise='all'))
        k = 0
        while True:
            yield collate([ds[(k + i) % len(ds)] for i in range(args.batch)])
            k += args.batch
    while True:
        yield {'images': torch.randint(0, 255, (args.batch, t, 3, 3, 224, 224),
                                       dtype=torch.uint8),
               'motions': torch.zeros(args.batch, t, 3),
               'labels': torch.rand(args.batch, t, 3, 224, 224),
               'valids': torch.ones(args.batch, t, 224, 224, dtype=torch.bool)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--batch', type=int, default=4)
    parser.add_argument('--history', type=int, default=5)
    parser.add_argument('--repeats', type=int, default=5)
    parser.add_argument('--threads', type=int, nargs='+', default=[1, 2])
    parser.add_argument('--modes', nargs='+', choices=('last', 'all'), default=['last', 'all'])
    parser.add_argument('--attention', default='local')
    parser.add_argument('--cell-size', type=float, default=1.832)
    parser.add_argument('--world', type=Path, help='simulated world (its cache is used)')
    parser.add_argument('--json', type=Path)
    args = parser.parse_args()
    geometry = BevGeometry(cell_size_m=args.cell_size)
    net = BevRenderNet(geometry, trinocular_rig(), BevRenderConfig(attention=args.attention))
    net.train()
    every = EveryFrameRenders(net)
    opt = torch.optim.AdamW(net.parameters(), lr=1e-4, weight_decay=0.05)
    gen = torch.Generator().manual_seed(0)
    batches = _batches(args, geometry)
    configs = [(n, mode) for n in args.threads for mode in args.modes]
    times: dict[tuple[int, str], dict[str, list[float]]] = {
        c: {s: [] for s in STAGES} for c in configs}
    for rep in range(args.repeats + 1):                  # the first round is warm-up
        for n, mode in configs:
            torch.set_num_threads(n)
            t = [time.perf_counter()]
            batch = next(batches)
            t.append(time.perf_counter())
            x = augment_normalized(batch['images'], gen, 0.1, 0.1, 0.1)
            t.append(time.perf_counter())
            if mode == 'all':
                out, label, valid = every(x, batch['motions']), batch['labels'], batch['valids']
            else:
                out = net(x, batch['motions'])
                label, valid = batch['labels'][:, -1], batch['valids'][:, -1]
            t.append(time.perf_counter())
            loss = masked_loss(out, label, valid, 'l1', ncc_weight=0.2)
            t.append(time.perf_counter())
            opt.zero_grad()
            loss.backward()
            t.append(time.perf_counter())
            torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
            opt.step()
            t.append(time.perf_counter())
            if rep:
                for s, a, b in zip(STAGES, t[:-1], t[1:]):
                    times[(n, mode)][s].append(b - a)
    result: dict[str, Any] = {
        'benchmark': 'training', 'provenance': provenance(), 'batch': args.batch,
        'history': args.history, 'attention': args.attention, 'cell_size_m': args.cell_size,
        'world': str(args.world) if args.world else None, 'configs': []}
    for n, mode in configs:
        med = {s: statistics.median(v) for s, v in times[(n, mode)].items()}
        step = sum(med.values())
        renders = args.batch * ((args.history + 1) if mode == 'all' else 1)
        result['configs'].append({'threads': n, 'supervise': mode, 'median_s': med,
                                  'step_s': step, 'windows_per_s': args.batch / step,
                                  'supervised_renders_per_s': renders / step})
        print(f'threads {n} supervise {mode:4s}: '
              + ', '.join(f'{s} {1e3 * v:.0f} ms' for s, v in med.items())
              + f' | step {step:.2f} s, {args.batch / step:.2f} windows/s, '
              f'{renders / step:.2f} supervised renders/s')
    out_path = args.json or (ROOT / 'bench' / 'results' /
                             f'training-{datetime.date.today().isoformat()}.json')
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(json.dumps(result, indent=1))
    print(f'wrote {out_path}')


if __name__ == '__main__':
    main()
