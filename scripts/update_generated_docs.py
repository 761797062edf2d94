"""Regenerate the parts of the docs that come from code: config/localizer*.yaml, README table.

    .venv/bin/python scripts/update_generated_docs.py

test/test_params.py fails when they are stale.
"""

from __future__ import annotations

from pathlib import Path
import re

from bevrender_ros.params import markdown_table, yaml_template

ROOT = Path(__file__).resolve().parents[1]
HEADER = (
    '# Parameters of the bevrender_ros localizer node (generated from bevrender_ros/params.py\n'
    '# by scripts/update_generated_docs.py; a test checks it). Keyed /** so that it applies\n'
    '# under any node name and namespace. The map and calibration paths point at the demo\n'
    '# world that `make demo` creates, relative to the repository; set your own map and\n'
    '# calibration (absolute, package://PKG/PATH, or relative; see README "Parameters").\n'
    '#   ros2 run bevrender_ros localizer --ros-args --params-file config/localizer.yaml\n')


DEMO_PATHS = {'map_path': '.cache/demo_world/map.tif',
              'cameras_file': '.cache/demo_world/cameras.yaml'}
#: The IPM baseline; the default renderer is the shipped network, with the model and matching
#: the template fills in for it (params.DEPENDENT_DEFAULTS).
IPM = {'renderer': 'ipm'}
NETWORK_HEADER = HEADER.replace(
    '#   ros2 run',
    '# The network renderer (the default: the shipped model, found in the package share) with\n'
    '# the matcher settings chosen for it (models/bevrender_offroad.md).\n#   ros2 run')
IPM_HEADER = HEADER.replace('localizer.yaml', 'localizer_ipm.yaml').replace(
    '#   ros2 run',
    '# The classical baseline: inverse perspective mapping, per-frame luma matching, each fix\n'
    '# cross-checked on the green share (matcher.cross_check_m).\n'
    '#   ros2 run')


def main() -> None:
    """Rewrite the generated files in place."""
    (ROOT / 'config' / 'localizer.yaml').write_text(NETWORK_HEADER + yaml_template(DEMO_PATHS))
    (ROOT / 'config' / 'localizer_ipm.yaml').write_text(
        IPM_HEADER + yaml_template({**DEMO_PATHS, **IPM}))
    readme = ROOT / 'README.md'
    text = readme.read_text()
    # The generated table (also an older one with fewer columns): its header row and rows.
    table = re.compile(r'\| parameter \| default \|.*\|\n(\|.*\|\n)+')
    readme.write_text(table.sub(lambda _m: markdown_table() + '\n', text, count=1))


if __name__ == '__main__':
    main()
