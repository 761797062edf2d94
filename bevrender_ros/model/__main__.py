"""``python -m bevrender_ros.model --params``: parameter counts per module at paper settings.

Options pick the attention variant(s), the BEV cell size, and a calibration file (the counts do
not depend on the rig, but the network is built for one).
"""

from __future__ import annotations

import argparse
import sys

from bevrender_ros.geometry import BevGeometry
from bevrender_ros.model.config import ATTENTION_VARIANTS, BevRenderConfig
from bevrender_ros.model.network import BevRenderNet
from bevrender_ros.model.params import count_parameters, format_parameter_table
from bevrender_ros.model.rig import trinocular_rig


def main(argv: list[str] | None = None) -> int:
    """Print parameter tables; returns the exit code."""
    parser = argparse.ArgumentParser(prog='python -m bevrender_ros.model',
                                     description='BEVRender network utilities.')
    parser.add_argument('--params', action='store_true',
                        help='print per-module and total parameter counts')
    parser.add_argument('--attention', choices=ATTENTION_VARIANTS + ('both',), default='both')
    parser.add_argument('--cell-size', type=float, default=BevGeometry().cell_size_m,
                        help='BEV cell size in metres (default: %(default)s, the paper grid)')
    parser.add_argument('--depth', type=int, default=2, help='module levels to list')
    parser.add_argument('--cameras', help='cameras.yaml (default: the example trinocular rig)')
    args = parser.parse_args(argv)
    if not args.params:
        parser.print_help()
        return 0
    if args.cameras:
        from bevrender_ros.calibration import load_cameras
        cameras = load_cameras(args.cameras)
    else:
        cameras = trinocular_rig()
    geometry = BevGeometry(cell_size_m=args.cell_size)
    variants = ATTENTION_VARIANTS if args.attention == 'both' else (args.attention,)
    for variant in variants:
        net = BevRenderNet(geometry, cameras, BevRenderConfig(attention=variant))
        counts = count_parameters(net, depth=args.depth)
        print(f'== attention={variant}  ({len(cameras)} views, '
              f'{geometry.cells_l}x{geometry.cells_w}x{geometry.cells_h} cells)')
        print(format_parameter_table(counts))
        print()
    return 0


if __name__ == '__main__':
    sys.exit(main())
