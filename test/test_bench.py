"""``bench/bench_pipeline.py --quick`` on the tiny world: the JSON holds every stage, with sane
numbers.

No timing thresholds here (targets are the benchmark's job, on a quiet machine); only that the
bench runs, measures what it says and writes what it prints.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bench import bench_pipeline
from bench.pipeline_cases import NAIVE_WINDOW, NaiveWindowRenderer, TimedModelRenderer
from bevrender_ros.geometry import BevGeometry, SE2

ROOT = Path(__file__).resolve().parents[1]


def test_the_bench_is_a_script_of_the_source_tree_not_a_subcommand(tmp_path: Path) -> None:
    """``python bench/bench_pipeline.py --help`` runs from anywhere (it finds this checkout's
    package itself); ``bevrender`` has no ``bench`` subcommand and the package no bench module."""
    import os
    import pkgutil
    import subprocess
    import sys
    import bevrender_ros
    from bevrender_ros import cli
    env = {k: v for k, v in os.environ.items() if k != 'PYTHONPATH'}
    done = subprocess.run([sys.executable, str(ROOT / 'bench' / 'bench_pipeline.py'), '--help'],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    for option in ('--world', '--model', '--json', '--quick', '--rounds', '--warmup',
                   '--no-network', '--cases', '--no-results'):
        assert option in done.stdout
    with pytest.raises(SystemExit):
        cli.build_parser().parse_args(['bench', '--quick'])
    assert 'bench' not in {m.name for m in pkgutil.iter_modules(bevrender_ros.__path__)}


def test_quick_bench_writes_stages_and_sane_numbers(tiny_world: Path, tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / 'bench.json'
    # --param reaches every case (here luma, IPM's own default, written out): on the tiny
    # world's first frames the green share finds no fix for the check below, neither matched
    # (gray_chromaticity) nor as IPM's cross-check, which then rejects every fix.
    code = bench_pipeline.main(['--world', str(tiny_world), '--quick', '--no-network',
                                '--no-results', '--json', str(out), '--warmup', '1',
                                '--rounds', '3', '--param', 'gray_chromaticity=false',
                                '--param', 'gray_weights=[0.299, 0.587, 0.114]',
                                '--param', 'matcher.cross_check_m=0'])
    assert code == 0
    printed = capsys.readouterr().out
    record = json.loads(out.read_text())
    assert {'command', 'git_revision', 'cpu', 'date'} <= set(record['provenance'])
    rows = {r['name']: r for r in record['cases']}
    assert {'ipm 3cam 100m', 'ipm 3cam 200m', 'ipm 1cam 200m', 'ipm 2cam 200m',
            'matcher-only 200m'} <= set(rows)
    for name, row in rows.items():
        assert name in printed
        stages = row['stages']
        expected = {'match', 'total'} if row['renderer'] == 'matcher' else \
            {'decode', 'render', 'match', 'filter', 'total'}
        assert expected <= set(stages), (name, stages)
        for stage, s in stages.items():
            assert s['n'] == 3, (name, stage)
            assert 0.0 <= s['min_ms'] <= s['median_ms'] <= s['p95_ms'] < 60_000.0, (name, s)
        parts = sum(stages[k]['min_ms'] for k in expected - {'total'})
        assert stages['total']['median_ms'] >= 0.5 * parts  # total covers its stages
    assert rows['ipm 1cam 200m']['cameras'] == 1 and rows['ipm 3cam 200m']['cameras'] == 3
    assert rows['ipm 3cam 200m']['fixes_accepted'] >= 1  # it really localized
    ratios = record['ratios']
    # (IPM's masked BEV matches a smaller bounding box than the ideal all-valid one: no order.)
    assert ratios['ipm_over_matcher_only'] > 0.0 and math.isfinite(ratios['ipm_100m_over_200m'])
    assert rows['matcher-only 200m']['stages']['match']['median_ms'] > 0.5  # a real NCC ran
    assert 'skipped' in record['training']
    assert record['peak_rss_mb'] > 0


def test_cases_filter_runs_only_the_named_cases(tiny_world: Path, tmp_path: Path) -> None:
    out = tmp_path / 'bench.json'
    assert bench_pipeline.main(['--world', str(tiny_world), '--quick', '--no-network',
                                '--cases', 'ipm 3cam 200m', '--no-results', '--json', str(out),
                                '--warmup', '1', '--rounds', '2']) == 0
    names = {r['name'] for r in json.loads(out.read_text())['cases']}
    assert names == {'ipm 3cam 200m', 'matcher-only 200m'}
    assert bench_pipeline.main(['--world', str(tiny_world), '--quick', '--no-network',
                                '--cases', 'no such case', '--no-results']) == 2


class _StubNet:
    """Counts network calls; the state is a (1, 3, 4, 4) tensor, the render its sigmoid."""

    def __init__(self) -> None:
        self.steps = 0

    def init_state(self, batch: int) -> Any:
        import torch
        return torch.zeros(batch, 3, 4, 4)

    def step(self, images: Any, state: Any, motion: Any) -> Any:
        self.steps += 1
        return state + images.mean() + motion.sum()

    def render(self, state: Any) -> Any:
        return state.sigmoid()


def test_naive_window_runs_six_steps_per_frame_and_incremental_one() -> None:
    pytest.importorskip('torch')
    from bevrender_ros.model.renderer import ModelRenderer
    geometry = BevGeometry()
    images = [np.full((20, 30, 3), 100, np.uint8)] * 3
    naive_net, inc_net = _StubNet(), _StubNet()
    naive = NaiveWindowRenderer(naive_net, geometry, (8, 8), 3)
    inc = TimedModelRenderer(ModelRenderer(inc_net, geometry, (8, 8), 3, threads=None))
    for i in range(NAIVE_WINDOW + 2):
        for renderer in (naive, inc):
            bev, valid = renderer.render(images, SE2(0.5 * i, 0.0, 0.0))
            assert bev.dtype == np.uint8 and bev.shape == (4, 4, 3) and valid.all()
            assert {'preprocess', 'network'} <= set(renderer.last)
    frames = NAIVE_WINDOW + 2
    assert inc_net.steps == frames
    assert naive_net.steps == sum(min(i + 1, NAIVE_WINDOW) for i in range(frames))
    assert naive.last['window_frames'] == NAIVE_WINDOW


def test_quick_bench_times_the_network_paths(tiny_world: Path, tmp_path: Path) -> None:
    """The network rows (incremental and the naive window) go through the localizer too."""
    out = tmp_path / 'bench.json'
    code = bench_pipeline.main(['--world', str(tiny_world), '--quick', '--no-results', '--json',
                                str(out), '--warmup', '1', '--rounds', '2'])
    assert code == 0
    rows = {r['name']: r for r in json.loads(out.read_text())['cases']}
    network = [r for r in rows.values() if r['renderer'] not in ('ipm', 'matcher')]
    assert network, sorted(rows)
    for row in network:
        assert row['stages']['network']['median_ms'] > 0.0, row['name']
    # Started 80 m off, the estimate stays unconfirmed: the IPM view searches on its own.
    assert rows['bevrender 3cam 200m unconfirmed']['stages']['find']['median_ms'] > 0.0
    assert 'unconfirmed_over_checked_total' in json.loads(out.read_text())['ratios']


def _tune_matching(world: Path, out: Path, *args: str) -> dict[str, Any]:
    """Run ``bench/tune_matching.py`` on ``world`` with IPM; its JSON record."""
    import subprocess
    import sys
    root = Path(__file__).resolve().parents[1]
    subprocess.run([sys.executable, str(root / 'bench' / 'tune_matching.py'), '--world',
                    str(world), '--method', 'ipm', *args, '--json', str(out)], check=True,
                   cwd=root, capture_output=True, text=True, timeout=300)
    return json.loads(out.read_text())


def test_tune_matching_reports_every_combination(tiny_world: Path, tmp_path: Path) -> None:
    record = _tune_matching(tiny_world, tmp_path / 'tune.json', '--weights', 'luma', '1,0,0',
                            '--fusion', '1', '4')
    combos = {(r['weights'], r['fusion_frames']) for r in record['rows']}
    assert combos == {('luma', 1.0), ('luma', 4.0), ('1,0,0', 1.0), ('1,0,0', 4.0)}
    for row in record['rows']:  # an accepted fix is its peak: never more fixes than peaks
        assert 0.0 <= row['fix_match'] <= row['peak_match'] <= 1.0
    assert record['best'] in record['rows']


def test_tune_matching_in_the_closed_loop_ranks_by_the_filtered_error(tiny_world: Path,
                                                                      tmp_path: Path) -> None:
    record = _tune_matching(tiny_world, tmp_path / 'tune.json', '--min-sigma', '0.5', '3',
                            '--filter')
    assert record['filter'] is True
    assert [r['min_sigma_m'] for r in record['rows']] == [0.5, 3.0]
    assert record['best'] == min(record['rows'], key=lambda r: r['filtered_mean_m'])


def test_fix_bias_finds_a_run_of_fixes_off_together_and_nothing_in_noise() -> None:
    from bench.fix_bias import biased_runs
    rng = np.random.default_rng(3)
    travel = np.arange(200, dtype=float)  # a fix every metre
    err = rng.normal(0.0, 0.5, (200, 2))
    assert biased_runs(travel, err) == []
    err[80:140, 0] += 3.5  # 60 m of fixes 3.5 m ahead of the truth
    runs = biased_runs(travel, err, threshold_m=2.0, smooth_m=10.0)
    assert len(runs) == 1
    run = runs[0]
    # The trailing 10 m average crosses 2 m a few fixes into the run and leaves it a few after.
    assert 80 <= run['start_m'] <= 88 and 138 <= run['end_m'] <= 146
    assert run['mean_err_m'][0] == pytest.approx(3.5, abs=0.4)
    assert abs(run['mean_err_m'][1]) < 0.4
    assert biased_runs(travel, err, min_fixes=100) == []


def test_agreement_bins_fixes_by_how_far_the_second_cue_put_the_vehicle(tmp_path: Path) -> None:
    """``calibrate_covariance.py agreement`` on a recording whose fixes are 0.2 m off where the
    second cue agreed within 0.5 m and 3 m off where it lay 1-1.5 m away; unchecked frames
    (nan: a quality gate failed first) are left out."""
    from bench.calibrate_covariance import agreement
    n = 30
    truth = np.zeros((n, 3))
    truth[:, 0] = np.arange(n)
    dist = np.full(n, np.nan)
    dist[:10], dist[10:20] = 0.2, 1.2
    peak = truth.copy()
    peak[:10, 1], peak[10:20, 1] = 0.2, 3.0
    cov = np.tile(np.eye(2) * 0.25, (n, 1, 1))
    path = tmp_path / 'rec.npz'
    np.savez(path, truth=truth, peak=peak, cov=cov, cross_check_m=dist,
             meta=json.dumps({'world': 'synthetic'}))
    bins = {(row['from_m'], row['to_m']): row for row in agreement([path])['rec']['bins']}
    assert agreement([path])['rec']['checked'] == 20
    near, off = bins[(0.0, 0.3)], bins[(1.0, 1.5)]
    assert (near['fixes'], off['fixes']) == (10, 10)
    assert near['err_median_m'] == pytest.approx(0.2) and near['over_2m'] == 0.0
    assert off['err_median_m'] == pytest.approx(3.0) and off['over_2m'] == 1.0
    assert off['nees_mean'] == pytest.approx(9.0 / 0.25)
    assert bins[(0.3, 0.5)]['fixes'] == 0 and bins[(0.3, 0.5)]['err_median_m'] is None
