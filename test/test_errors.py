"""The one error tree (:mod:`bevrender_ros.errors`) and the one-line exit of every tool."""

from __future__ import annotations

import ast
import builtins
import os
from pathlib import Path
import subprocess
import sys

import pytest

from bevrender_ros import cli, errors
from bevrender_ros.errors import BevrenderError

PACKAGE = Path(errors.__file__).resolve().parent
BUILTIN_EXCEPTIONS = {name for name, value in vars(builtins).items()
                      if isinstance(value, type) and issubclass(value, BaseException)}


def _exception_classes_outside_errors_py() -> list[str]:
    """``file:line class`` of every class in the package that derives directly from a built-in
    exception, except in errors.py."""
    found = []
    for path in sorted(PACKAGE.rglob('*.py')):
        if path.name == 'errors.py' and path.parent == PACKAGE:
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ClassDef) and any(
                    isinstance(b, ast.Name) and b.id in BUILTIN_EXCEPTIONS for b in node.bases):
                found.append(f'{path.relative_to(PACKAGE)}:{node.lineno} {node.name}')
    return found


def test_every_exception_class_is_in_the_tree() -> None:
    assert _exception_classes_outside_errors_py() == []
    tree = [v for v in vars(errors).values() if isinstance(v, type) and issubclass(v, Exception)]
    assert len(tree) >= 11
    assert all(issubclass(cls, BevrenderError) for cls in tree)


def test_old_import_paths_name_the_same_classes_with_their_old_bases() -> None:
    from bevrender_ros.calibration import CalibrationError
    from bevrender_ros.images import ImageDecodeError
    from bevrender_ros.localizer import NotInitialized
    from bevrender_ros.maps import MapError
    from bevrender_ros.messages import MessageError
    from bevrender_ros.model.export import ModelLoadError
    from bevrender_ros.params import ConfigError
    from bevrender_ros.recording import RecordingError
    from bevrender_ros.sim.simulate import SimError
    from bevrender_ros.sim.trajectory import TrajectoryError
    from bevrender_ros.training.config import ConfigError as TrainingConfigError
    assert ConfigError is TrainingConfigError is errors.ConfigError  # one ConfigError
    value_errors = (CalibrationError, ImageDecodeError, MapError, MessageError, ConfigError,
                    RecordingError, SimError)
    runtime_errors = (ModelLoadError, NotInitialized, TrajectoryError)
    for cls in value_errors + runtime_errors:
        assert cls is getattr(errors, cls.__name__)
    assert all(issubclass(cls, ValueError) for cls in value_errors)  # old handlers still match
    assert all(issubclass(cls, RuntimeError) for cls in runtime_errors)


def _boom(_args: object) -> int:
    raise errors.RecordingError('bag/: no camera topic /cam_front/image_raw')


def test_bevrender_turns_any_tree_error_into_one_line_and_exit_2(monkeypatch, capsys) -> None:
    from bevrender_ros import replay
    monkeypatch.setattr(replay, 'run', _boom)  # registered as the subcommand's func
    assert cli.main(['replay', 'nowhere']) == 2
    err = capsys.readouterr().err
    assert err == 'bevrender replay: bag/: no camera topic /cam_front/image_raw\n'


def test_a_bug_keeps_its_traceback(monkeypatch) -> None:
    from bevrender_ros import replay

    def bug(_args: object) -> int:
        raise KeyError('not a user error')
    monkeypatch.setattr(replay, 'run', bug)
    with pytest.raises(KeyError):
        cli.main(['replay', 'nowhere'])


def test_simulate_reports_any_tree_error_in_one_line(monkeypatch, tmp_path: Path,
                                                     capsys) -> None:
    import importlib
    simulate_mod = importlib.import_module('bevrender_ros.sim.simulate')

    def fails(*_a: object, **_k: object) -> None:
        raise errors.MapError('ortho.tif: not a GeoTIFF')
    monkeypatch.setattr(simulate_mod, 'simulate', fails)
    assert cli.main(['simulate', '--out', str(tmp_path / 'w'), '--quiet']) == 2
    assert capsys.readouterr().err == 'bevrender simulate: error: ortho.tif: not a GeoTIFF\n'


def test_card_of_a_missing_model_is_one_line(tmp_path: Path, capsys) -> None:
    assert cli.main(['card', '--model', str(tmp_path / 'missing.pt')]) == 2
    err = capsys.readouterr().err
    assert err.startswith('bevrender card: ') and 'does not exist' in err
    assert err.count('\n') == 1


def test_localizer_with_a_bad_map_says_one_line_and_exits_2(tmp_path: Path,
                                                            tiny_world: Path) -> None:
    """The node's start-up: a tree error from the map loader -> one line, exit 2."""
    root = PACKAGE.parent
    env = dict(os.environ, PYTHONPATH=str(root))
    cameras = tiny_world / 'cameras.yaml'  # a good calibration: the map is what is wrong
    result = subprocess.run(
        [sys.executable, '-m', 'bevrender_ros.node', '--ros-args',
         '-p', f'map_path:={tmp_path / "missing.tif"}', '-p', f'cameras_file:={cameras}'],
        env=env, capture_output=True, text=True, timeout=120)
    assert result.returncode == 2, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith('localizer: cannot start: '), result.stderr
    assert 'missing.tif' in lines[0]
