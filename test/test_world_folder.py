"""The world-folder layout in one place (:mod:`bevrender_ros.world_folder`)."""

from __future__ import annotations

from pathlib import Path

import pytest

from bevrender_ros.errors import BevrenderError, WorldError
from bevrender_ros.world_folder import GENERATOR, WORLD_FILES, WorldFolder


def test_paths_of_a_world_folder(tmp_path: Path) -> None:
    world = WorldFolder(str(tmp_path / 'offroad-7'))
    assert world.root == tmp_path / 'offroad-7' and world.name == 'offroad-7'
    assert world.map_path == tmp_path / 'offroad-7' / 'map.tif'
    assert world.cameras_path == tmp_path / 'offroad-7' / 'cameras.yaml'
    assert world.bag_path == tmp_path / 'offroad-7' / 'bag'
    assert world.meta_path == tmp_path / 'offroad-7' / 'world.yaml'
    assert not world.has_recording()
    assert WorldFolder(tmp_path) == WorldFolder(str(tmp_path))


def test_a_folder_without_world_yaml_is_a_hand_made_world(tmp_path: Path) -> None:
    world = WorldFolder(tmp_path)
    assert world.meta() == {}
    world.check_complete()  # accepted: map, cameras and bag gathered by hand
    assert not world.is_generated()
    assert not world.was_made_with('offroad', 1, 10)


def test_an_unfinished_or_unreadable_world_is_refused(tmp_path: Path) -> None:
    world = WorldFolder(tmp_path)
    world.meta_path.write_text(f'generator: {GENERATOR}\nstatus: incomplete\n')
    assert world.is_generated()
    with pytest.raises(WorldError, match="status 'incomplete', expected 'complete'"):
        world.check_complete()
    for junk in ('a: [1, 2', '- just\n- a list\n', b'\xff\xfe'):
        if isinstance(junk, bytes):
            world.meta_path.write_bytes(junk)
        else:
            world.meta_path.write_text(junk)
        with pytest.raises(WorldError, match='not a readable world description'):
            world.meta()
        with pytest.raises(BevrenderError):  # a CLI reports it in one line
            world.check_complete()
        assert not world.is_generated() and not world.was_made_with('offroad', 1, 10)


def test_was_made_with_compares_preset_seed_and_frames(tmp_path: Path) -> None:
    world = WorldFolder(tmp_path)
    world.meta_path.write_text(f'generator: {GENERATOR}\nstatus: complete\npreset: hard\n'
                               'seed: 12\nframes: 90\n')
    assert not world.was_made_with('hard', 12, 90)   # made before worlds had a DEM
    world.dem_path.write_bytes(b'')
    assert world.was_made_with('hard', 12, 90)
    assert not world.was_made_with('hard', 12, 91)
    assert not world.was_made_with('offroad', 12, 90)
    assert not world.was_made_with('hard', 13, 90)
    world.meta_path.write_text('status: complete\npreset: hard\nseed: twelve\nframes: 90\n')
    assert not world.was_made_with('hard', 12, 90)


def test_the_simulator_writes_this_layout(tiny_world: Path) -> None:
    import importlib
    simulate_mod = importlib.import_module('bevrender_ros.sim.simulate')  # the module
    assert WORLD_FILES == simulate_mod.WORLD_FILES and GENERATOR == simulate_mod.GENERATOR
    world = WorldFolder(tiny_world)
    assert world.has_recording() and world.map_path.is_file() and world.cameras_path.is_file()
    assert world.dem_path.is_file()
    world.check_complete()
    assert world.is_generated()
    assert world.was_made_with('offroad', 5, 36)  # conftest's tiny_world
    assert sorted(p.name for p in tiny_world.iterdir()) == sorted(WORLD_FILES)
