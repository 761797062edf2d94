"""CPU speed of the BEVRender network: median ms of ``step`` + ``render`` per frame.

Batch 1, three 224 x 224 views (the example trinocular rig), paper settings, eval mode,
``torch.inference_mode``, 2 threads by default. Measures both attention variants and both BEV
extents (cell size 0.916 m: the paper's 25.6 m grid; 1.832 m: a grid covering the 51.3 m
render), eager and as the exported TorchScript file the node loads. The configurations are timed
round-robin, one call each per round, so that noise from other processes on shared cores hits
them alike; the median and the 90th percentile are reported.

    python bench/bench_model.py [--repeats 40] [--threads 2] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import statistics
import sys
import tempfile
import time
from typing import Any, Callable

import torch

from bevrender_ros.geometry import BevGeometry
from bevrender_ros.model import BevRenderConfig, BevRenderNet, count_parameters
from bevrender_ros.model.export import export_torchscript, load_exported
from bevrender_ros.model.rig import trinocular_rig

EXTENTS = {'25.6m': 0.916, '51.3m': 1.832}


def _runner(module: Any, images: torch.Tensor, motion: torch.Tensor
            ) -> tuple[Callable[[], None], Callable[[], None], Callable[[], None]]:
    """Closures timing step + render, step only, render only, keeping the recurrent state."""
    holder = {'state': module.init_state(1)}

    def step() -> None:
        holder['state'] = module.step(images, holder['state'], motion)

    def render() -> None:
        module.render(holder['state'])

    def both() -> None:
        step()
        render()

    return both, step, render


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--repeats', type=int, default=40)
    parser.add_argument('--warmup', type=int, default=5)
    parser.add_argument('--threads', type=int, default=2)
    parser.add_argument('--variants', nargs='+', default=['global', 'local'])
    parser.add_argument('--extents', nargs='+', default=list(EXTENTS), choices=list(EXTENTS))
    parser.add_argument('--no-script', action='store_true', help='eager only')
    parser.add_argument('--json', type=Path, help='write the results here')
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    rig = trinocular_rig()
    images = torch.randn(1, len(rig), 3, 224, 224)
    motion = torch.tensor([[0.5, 0.02, 0.01]])
    cases: dict[str, dict[str, Any]] = {}
    tmp = tempfile.TemporaryDirectory()
    for variant in args.variants:
        for extent in args.extents:
            geom = BevGeometry(cell_size_m=EXTENTS[extent])
            net = BevRenderNet(geom, rig, BevRenderConfig(attention=variant)).eval()
            params = count_parameters(net)['total']
            modules = {'eager': net}
            if not args.no_script:
                path = Path(tmp.name) / f'{variant}_{extent}.ts'
                export_torchscript(net, path, {'git_revision': 'bench'})
                modules['torchscript'] = load_exported(path, geom, rig)[0]
            for kind, module in modules.items():
                cases[f'{variant:6s} {extent} {kind}'] = {
                    'variant': variant, 'extent': extent, 'kind': kind, 'params': params,
                    'fns': _runner(module, images, motion), 'times': ([], [], [])}
    with torch.inference_mode():
        for _ in range(args.warmup):
            for case in cases.values():
                case['fns'][0]()
        for _ in range(args.repeats):
            for case in cases.values():
                for fn, times in zip(case['fns'], case['times']):
                    t0 = time.perf_counter()
                    fn()
                    times.append((time.perf_counter() - t0) * 1e3)
    results = []
    print(f'torch {torch.__version__}, {args.threads} threads, batch 1, {len(rig)} x 224 x 224, '
          f'{args.repeats} rounds')
    print(f'{"case":28s} {"params":>10s} {"step+render":>12s} {"p90":>7s} {"step":>7s} '
          f'{"render":>7s}   (ms)')
    for name, case in cases.items():
        both, step, render = case['times']
        row = {k: case[k] for k in ('variant', 'extent', 'kind', 'params')}
        row.update(step_render_ms=statistics.median(both),
                   step_render_p90_ms=sorted(both)[int(0.9 * (len(both) - 1))],
                   step_ms=statistics.median(step), render_ms=statistics.median(render))
        results.append(row)
        print(f'{name:28s} {row["params"]:>10,} {row["step_render_ms"]:>12.1f} '
              f'{row["step_render_p90_ms"]:>7.1f} {row["step_ms"]:>7.1f} '
              f'{row["render_ms"]:>7.1f}')
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({'threads': args.threads, 'repeats': args.repeats,
                                         'torch': torch.__version__, 'results': results},
                                        indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
