"""Randomized map styles (preset offroad-varied); the other presets stay bit-identical."""

from __future__ import annotations

from dataclasses import replace
import hashlib

import numpy as np
import yaml

from simtest_utils import read_bag

from bevrender_ros.sim import objects as sim_objects, styles, world
from bevrender_ros.sim.presets import PRESETS, STYLED_PRESETS, WorldParams
from bevrender_ros.sim.simulate import simulate

#: Digests (sha256, first 16 hex) of ``offroad`` seed 3 on a 380 m map, 2 frames, made by the
#: code before map styles existed (commit 7f487ff): map.tif and the six camera images.
OFFROAD_3_MAP = 'fb00fc3d033fd7ee'
OFFROAD_3_IMAGES = {'8b56075f23fcc212', '0456a9cdedd24c08', 'a4c47d6297b409dd',
                    '76415879fcd3ee0a', '2217a0253e40f7c5', '96297ec6d1d1b4a2'}


def test_styles_are_drawn_from_the_seed_alone():
    a, b = styles.draw_style(201), styles.draw_style(201)
    assert a == b
    drawn = [styles.draw_style(s) for s in range(200, 260)]
    assert {d.season for d in drawn} == set(styles.SEASONS)
    forest = [d.world['forest_fraction'] for d in drawn]
    assert max(forest) - min(forest) > 0.25
    assert len({d.soil_tint for d in drawn}) > 1
    assert 'offroad-varied' in PRESETS and STYLED_PRESETS == {'offroad-varied'}
    assert yaml.safe_dump(a.to_dict())  # plain data for world.yaml


def _small_world(seed: int, style: styles.MapStyle | None):
    params = WorldParams(size_m=120.0)
    if style is not None:
        params = replace(styles.style_world_params(params, style), size_m=120.0)
    rng = np.random.default_rng(seed)
    ground = world.generate_ground(params, rng)
    if style is not None:
        styles.apply_ground_style(ground, style, styles.style_rng(seed, 1))
    objects = sim_objects.place_objects(ground, params, rng)
    if style is not None:
        styles.apply_object_style(objects, style, styles.style_rng(seed, 2))
    return ground, objects


def test_a_style_changes_the_look_and_keeps_objects_off_the_ground():
    plain, _ = _small_world(5, None)
    looks = []
    for seed in (201, 204, 206):
        ground, objects = _small_world(5, styles.draw_style(seed))
        assert np.all((ground.albedo >= 0) & (ground.albedo <= 1))
        looks.append(ground.albedo.reshape(-1, 3).mean(axis=0))
        crowns = objects.kind == sim_objects.CROWN
        trunks = objects.kind == sim_objects.TRUNK
        # Crowns sit above the ground, trunks reach their crowns.
        assert np.all(objects.centre[crowns, 2] - objects.axes[crowns, 2]
                      >= objects.ground_z[crowns] - 1e-3)
        top_trunk = objects.centre[trunks, 2] + objects.axes[trunks, 2]
        assert np.all(top_trunk >= objects.centre[crowns, 2] - 1e-3)
    mean_plain = plain.albedo.reshape(-1, 3).mean(axis=0)
    assert max(float(np.abs(m - mean_plain).max()) for m in looks) > 0.03
    assert float(np.abs(looks[0] - looks[1]).max()) > 0.01


def _digest(summary) -> tuple[str, set[str]]:
    images = {hashlib.sha256(bytes(m.data)).hexdigest()[:16]
              for topic, msgs in read_bag(summary.bag_path).items()
              if topic.endswith('image_raw') for _, m in msgs}
    return hashlib.sha256(summary.map_path.read_bytes()).hexdigest()[:16], images


def test_offroad_is_bit_identical_and_varied_differs(tmp_path):
    kwargs = dict(seed=3, frames=2, map_size_m=380.0, progress=False, workers=1)
    plain = simulate(tmp_path / 'offroad', preset='offroad', **kwargs)
    assert _digest(plain) == (OFFROAD_3_MAP, OFFROAD_3_IMAGES)
    assert 'style' not in yaml.safe_load(plain.world_path.read_text())
    varied = simulate(tmp_path / 'varied', preset='offroad-varied', **kwargs)
    meta = yaml.safe_load(varied.world_path.read_text())
    assert meta['style']['season'] == styles.draw_style(3).season
    assert _digest(varied)[0] != OFFROAD_3_MAP
