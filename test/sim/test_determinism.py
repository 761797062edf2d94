"""Same seed -> byte-identical output, whatever the number of render workers."""

from __future__ import annotations

import hashlib

from simtest_utils import read_bag

from bevrender_ros.sim import simulate


def _digest(summary) -> tuple[str, dict[str, list[str]]]:
    images = {}
    for topic, msgs in read_bag(summary.bag_path).items():
        if topic.endswith('image_raw'):
            images[topic] = [hashlib.sha256(bytes(m.data)).hexdigest() for _, m in msgs]
    return hashlib.sha256(summary.map_path.read_bytes()).hexdigest(), images


def test_same_seed_same_bytes(tmp_path):
    kwargs = dict(preset='hard', seed=11, frames=8, map_size_m=380.0, progress=False)
    a = simulate(tmp_path / 'a', workers=1, **kwargs)
    b = simulate(tmp_path / 'b', workers=2, **kwargs)
    assert _digest(a) == _digest(b)
    c = simulate(tmp_path / 'c', **{**kwargs, 'seed': 12, 'frames': 2})
    map_a, images_a = _digest(a)
    map_c, images_c = _digest(c)
    assert map_a != map_c
    assert images_a['/cam_front/image_raw'][0] != images_c['/cam_front/image_raw'][0]
