"""Example panels of a trained model: camera views, the label (map crop) and the render.

``python -m bevrender_ros.training.figures --model models/X.pt --world W --out docs/images/X.png``
runs the model over the world's frames like the node (recurrent, VIO motions) and writes one row
per chosen frame: left / front / right camera (network input), the map crop at the true pose
(the training label) and the network's render, all heading-up.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from bevrender_ros.calibration import load_cameras
from bevrender_ros.geometry import SE2
from bevrender_ros.maps import crop_heading_up, load_map
from bevrender_ros.model.renderer import ModelRenderer
from bevrender_ros.training.cache import build_cache, SequenceSource


def panel(model: Path, world: Path, frames: list[int], cache_dir: str = '.cache/datasets'
          ) -> np.ndarray:
    """``(rows * 224, 5 * 224, 3)`` uint8 RGB panel for the given frame indices."""
    cameras = load_cameras(world / 'cameras.yaml')
    renderer = ModelRenderer.load(model, cameras)
    g = renderer.geometry
    cache = build_cache(SequenceSource.from_world(world), g, renderer.input_size, cache_dir)
    geo_map = load_map(world / 'map.tif')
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--model', type=Path, required=True)
    parser.add_argument('--world', type=Path, required=True)
    parser.add_argument('--frames', type=int, nargs='+', default=[60, 150, 240])
    parser.add_argument('--out', type=Path, required=True)
    args = parser.parse_args()
    image = panel(args.model, args.world, args.frames)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    print(f'wrote {args.out}: columns left, front, right camera, label (map crop), render')


if __name__ == '__main__':
    main()
