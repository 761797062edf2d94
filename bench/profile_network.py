"""Where the network's per-frame time goes: torch's operator profile of step + render.

Runs the exported model's eager twin (the same weights, from a training checkpoint, or a
fresh network of the default configuration) on one frame of random 224 x 224 views, the way
the node does (one recurrent step, one render, ``inference_mode``), with ``--threads`` torch
threads, and prints/writes the operators by self CPU time and the module-level split
(backbone, warp, encoder, render head).

    python bench/profile_network.py [--checkpoint checkpoints/offroad-stage2/best.pt]
        [--threads 1] [--frames 10] [--out bench/results/profile-network-<date>.txt]
"""

from __future__ import annotations

import argparse
import datetime
import json
from pathlib import Path
import statistics
import time
from typing import Callable

import torch
from torch.profiler import profile, ProfilerActivity

from bevrender_ros.geometry import BevGeometry
from bevrender_ros.model import BevRenderConfig, BevRenderNet
from bevrender_ros.model.rig import trinocular_rig
from bevrender_ros.provenance import provenance

ROOT = Path(__file__).resolve().parents[1]


def _median_ms(fn: Callable[[], object], runs: int) -> float:
    for _ in range(3):
        fn()
    samples = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(samples)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--checkpoint', type=Path, help='training checkpoint (default: fresh)')
    parser.add_argument('--threads', type=int, default=1)
    parser.add_argument('--frames', type=int, default=10)
    parser.add_argument('--out', type=Path)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.checkpoint:
        from bevrender_ros.training.checkpoints import load_checkpoint, model_from_checkpoint
        net = model_from_checkpoint(load_checkpoint(args.checkpoint))
    else:
        net = BevRenderNet(BevGeometry(cell_size_m=1.832), trinocular_rig(),
                           BevRenderConfig(attention='local'))
    net.eval()
    v = net.num_views
    x = torch.randn(1, v, 3, net.input_height, net.input_width)
    motion = torch.tensor([[1.0, 0.1, 0.01]])
    lines = [json.dumps(provenance())]
    with torch.inference_mode():
        state = net.step(x, net.init_state(1), motion)
        feats = net.backbone(x.reshape(v, 3, net.input_height, net.input_width))
        feats = feats.reshape(1, v, *feats.shape[1:])
        prev, prev_valid = net.warp(state[0], state[1], motion)
        query = net.bev_query
        parts = {
            'step + render': lambda: net.render(net.step(x, state, motion)),
            'backbone (3 views)': lambda: net.backbone(
                x.reshape(v, 3, net.input_height, net.input_width)),
            'warp': lambda: net.warp(state[0], state[1], motion),
            'encoder': lambda: net.encoder(query, prev, prev_valid, feats),
            'render head': lambda: net.render(state),
        }
        lines.append(f'median ms per call, {args.threads} thread(s), {args.frames} runs:')
        for name, fn in parts.items():
            lines.append(f'  {name:20s} {_median_ms(fn, args.frames):7.2f}')
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(args.frames):
                net.render(net.step(x, state, motion))
    lines.append(f'operators over {args.frames} frames (step + render), by self CPU time:')
    lines.append(prof.key_averages().table(sort_by='self_cpu_time_total', row_limit=20))
    text = '\n'.join(lines)
    print(text)
    out = args.out or (ROOT / 'bench' / 'results' /
                       f'profile-network-{datetime.date.today().isoformat()}.txt')
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text + '\n')
    print(f'wrote {out}')


if __name__ == '__main__':
    main()
