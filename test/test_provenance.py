"""Provenance: the git revision marks modified source, not the results being written."""

from __future__ import annotations

from pathlib import Path
import subprocess

from bevrender_ros.provenance import git_revision


def _git(repo: Path, *args: str) -> None:
    subprocess.run(['git', *args], cwd=repo, check=True, capture_output=True)


def test_a_results_file_being_written_does_not_make_the_tree_dirty(tmp_path: Path) -> None:
    (tmp_path / 'bench' / 'results').mkdir(parents=True)
    (tmp_path / 'code.py').write_text('x = 1\n')
    (tmp_path / 'bench' / 'results' / 'benchmark.json').write_text('{}\n')
    _git(tmp_path, 'init', '-q')
    _git(tmp_path, 'add', '.')
    _git(tmp_path, '-c', 'user.name=t', '-c', 'user.email=t@t', 'commit', '-qm', 'init')
    clean = git_revision(tmp_path)
    assert clean != 'unknown' and not clean.endswith('+dirty')
    (tmp_path / 'bench' / 'results' / 'benchmark.json').write_text('{"world": 1}\n')
    assert git_revision(tmp_path / 'bench') == clean  # from a subfolder too
    (tmp_path / 'code.py').write_text('x = 2\n')
    assert git_revision(tmp_path) == clean + '+dirty'
