"""Figures of a trained model: example panels and the validation curve of its training runs.

``python -m bevrender_ros.training.figures --model models/X.pt --world W --out docs/images/X.png``
runs the model over the world's frames like the node (recurrent, VIO motions) and writes one row
per chosen frame: left / front / right camera (network input), the map crop at the true pose
(the training label) and the network's render, all heading-up.

``python -m bevrender_ros.training.figures --curve RUN_DIR [RUN_DIR ...] --out curve.png`` plots
the held-out NCC match rate and the validation loss of consecutive training runs (stages; each
run's ``metrics.jsonl``) against the cumulative optimiser step.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from bevrender_ros.calibration import load_cameras
from bevrender_ros.geometry import SE2
from bevrender_ros.map_loading import load_map
from bevrender_ros.maps import crop_heading_up
from bevrender_ros.model.renderer import ModelRenderer
from bevrender_ros.training.cache import build_cache, SequenceSource
from bevrender_ros.world_folder import WorldFolder


def panel(model: Path, world: Path, frames: list[int], cache_dir: str = '.cache/datasets'
          ) -> np.ndarray:
    """``(rows * 224, 5 * 224, 3)`` uint8 RGB panel for the given frame indices."""
    cameras = load_cameras(WorldFolder(world).cameras_path)
    renderer = ModelRenderer.load(model, cameras)
    g = renderer.geometry
    cache = build_cache(SequenceSource.from_world(world), g, renderer.input_size, cache_dir)
    geo_map = load_map(WorldFolder(world).map_path)
    size = g.render_size
    rows = []
    for i in range(max(frames) + 1):
        bev, _ = renderer.render_prepared(cache.images[i], SE2(*cache.odom[i]),
                                          int(cache.stamps[i]))
        if i not in frames:
            continue
        views = [cv2.resize(np.asarray(v), (size, size)) for v in cache.images[i]]
        label, _ = crop_heading_up(geo_map, SE2(*cache.truth[i]), size, g.map_resolution)
        rows.append(np.concatenate(views + [label, bev], axis=1))
    return np.concatenate(rows, axis=0)


def validation_curve(run_dirs: list[Path], out: Path) -> None:
    """Plot match rate and val loss of consecutive runs against the cumulative step."""
    import json
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, (ax_rate, ax_loss) = plt.subplots(1, 2, figsize=(10, 3.6))
    offset = 0
    for run in run_dirs:
        entries = [json.loads(line) for line in (run / 'metrics.jsonl').read_text().splitlines()
                   if line.strip()]
        val = [e for e in entries if e.get('type') == 'val']
        # A resumed run appends to the same file: keep the last entry of each step.
        by_step = {int(e['step']): e for e in val}
        steps = sorted(by_step)
        rate = [100 * by_step[k].get('ncc', {}).get('match_rate', float('nan')) for k in steps]
        loss = [by_step[k].get('val_loss', float('nan')) for k in steps]
        x = [offset + k for k in steps]
        ax_rate.plot(x, rate, 'o-', label=run.name)
        ax_loss.plot(x, loss, 'o-', label=run.name)
        last_step = max([int(e['step']) for e in entries if 'step' in e], default=0)
        offset += last_step
    ax_rate.set(xlabel='optimiser step (cumulative over stages)',
                ylabel='NCC match < 10 m (%)', title='validation sequence (held out of training)')
    ax_loss.set(xlabel='optimiser step (cumulative over stages)', ylabel='validation loss',
                title='validation loss (each stage its own loss)')
    for ax in (ax_rate, ax_loss):
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--model', type=Path)
    parser.add_argument('--world', type=Path)
    parser.add_argument('--frames', type=int, nargs='+', default=[60, 150, 240])
    parser.add_argument('--curve', type=Path, nargs='+', metavar='RUN_DIR',
                        help='plot the validation curve of these runs instead of panels')
    parser.add_argument('--out', type=Path, required=True)
    args = parser.parse_args()
    if args.curve:
        validation_curve(args.curve, args.out)
        print(f'wrote {args.out}')
        return
    if args.model is None or args.world is None:
        parser.error('--model and --world are needed for panels (or give --curve)')
    image = panel(args.model, args.world, args.frames)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    print(f'wrote {args.out}: columns left, front, right camera, label (map crop), render')


if __name__ == '__main__':
    main()
