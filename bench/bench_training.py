"""CPU cost of one training step of the BEVRender network, by stage, and samples/s.

Stages of one step (batch B of windows of T = history + 1 frames, paper model, 3 views of
224 x 224): loading the batch from the dataset cache (``--world`` given) or random data, the
photometric augmentation + normalisation, the T - 1 history steps under ``no_grad``, the current
step with gradients, the render head, the backward pass and the AdamW update. Configurations
(threads) are timed round-robin so that load from other processes hits them alike.

    python bench/bench_training.py [--batch 4] [--repeats 5] [--threads 1 2]
        [--attention local] [--cell-size 1.832] [--world .cache/worlds/offroad-101]
        [--json bench/results/training.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import statistics
import time

import torch

from bevrender_ros.geometry import BevGeometry
from bevrender_ros.model import BevRenderConfig, BevRenderNet
from bevrender_ros.model.rig import trinocular_rig
from bevrender_ros.training.train import augment, collate, normalize_uint8
from bevrender_ros.training.validate import masked_loss


def _batches(args: argparse.Namespace, geometry: BevGeometry):
    """Yield batches: from a cached world, or random ones of the same shape."""
    if args.world:
        from bevrender_ros.training.cache import build_cache, SequenceSource
        from bevrender_ros.training.dataset import SampleConfig, split_frames, TRAIN, \
            WindowDataset
        cache = build_cache(SequenceSource.from_world(args.world), geometry, (224, 224))
        role, seg = split_frames(cache)
        ds = WindowDataset([cache], [role], [seg], TRAIN, SampleConfig())
        k = 0
        while True:
            yield collate([ds[(k + i) % len(ds)] for i in range(args.batch)])
            k += args.batch
    t = args.history + 1
    while True:
        yield {'images': torch.randint(0, 255, (args.batch, t, 3, 3, 224, 224),
                                       dtype=torch.uint8),
               'motions': torch.zeros(args.batch, t, 3),
               'label': torch.rand(args.batch, 3, 224, 224),
               'valid': torch.ones(args.batch, 224, 224, dtype=torch.bool)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--batch', type=int, default=4)
    parser.add_argument('--history', type=int, default=5)
    parser.add_argument('--repeats', type=int, default=5)
    parser.add_argument('--threads', type=int, nargs='+', default=[1, 2])
    parser.add_argument('--attention', default='local')
    parser.add_argument('--cell-size', type=float, default=1.832)
    parser.add_argument('--world', type=Path, help='simulated world (its cache is used)')
    parser.add_argument('--json', type=Path)
    args = parser.parse_args()
    geometry = BevGeometry(cell_size_m=args.cell_size)
    net = BevRenderNet(geometry, trinocular_rig(), BevRenderConfig(attention=args.attention))
    net.train()
    opt = torch.optim.AdamW(net.parameters(), lr=1e-4, weight_decay=0.05)
    gen = torch.Generator().manual_seed(0)
    batches = _batches(args, geometry)
    stages = ('data', 'augment', 'history', 'current', 'render', 'backward', 'optimizer')
    times: dict[int, dict[str, list[float]]] = {
        n: {s: [] for s in stages} for n in args.threads}
    for rep in range(args.repeats + 1):                  # the first round is warm-up
        for n in args.threads:
            torch.set_num_threads(n)
            t = [time.perf_counter()]
            batch = next(batches)
            t.append(time.perf_counter())
            x = normalize_uint8(augment(batch['images'], gen, 0.1, 0.1, 0.1))
            t.append(time.perf_counter())
            state = net.init_state(x.shape[0])
            with torch.no_grad():
                for i in range(x.shape[1] - 1):
                    state = net.step(x[:, i], state, batch['motions'][:, i])
            t.append(time.perf_counter())
            state = net.step(x[:, -1], state, batch['motions'][:, -1])
            t.append(time.perf_counter())
            out = net.render(state)
            t.append(time.perf_counter())
            loss = masked_loss(out, batch['label'], batch['valid'], 'l1')
            opt.zero_grad()
            loss.backward()
            t.append(time.perf_counter())
            torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
            opt.step()
            t.append(time.perf_counter())
            if rep:
                for s, a, b in zip(stages, t[:-1], t[1:]):
                    times[n][s].append(b - a)
    result = {'batch': args.batch, 'history': args.history, 'attention': args.attention,
              'cell_size_m': args.cell_size, 'world': str(args.world) if args.world else None,
              'threads': {}}
    for n in args.threads:
        med = {s: statistics.median(v) for s, v in times[n].items()}
        total = sum(med.values())
        result['threads'][n] = {'median_s': med, 'step_s': total,
                                'samples_per_s': args.batch / total}
        print(f'threads {n}: ' + ', '.join(f'{s} {1e3 * v:.0f} ms' for s, v in med.items())
              + f' | step {total:.2f} s, {args.batch / total:.2f} samples/s')
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1))


if __name__ == '__main__':
    main()
