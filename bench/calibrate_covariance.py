"""Calibrate the fix covariance and the integrity settings on validation worlds, and measure NEES.

Two steps, so that the slow one (rendering and matching) runs once per world and config:

``record``: run a node parameter file's localizer over a world with the filter off (every
search centred on VIO, the matcher's Mahalanobis gate off) and save, per frame, the truth, the
VIO pose, the NCC peak with its covariance and quality, and the per-frame gates' verdict
(``.npz``). With a 200 m search the peak hardly depends on where the search is centred, so the
recording stands for the closed loop's fixes.

``report``: from recordings, the fixes' NEES (2-DoF x/y against ground truth: mean, share
inside the 95 % chi-square bound 5.991), their error in the vehicle frame (forward / left:
a bias shows as a non-zero mean), and the ``cov_scale`` that makes the accepted fixes'
NEES mean 2; then replays the ROS-free fix supervisor + correction filter
(:class:`bevrender_ros.integrity.FixSupervisor`, the localizer's own) over the recorded fixes
and reports filtered APE against VIO alone and the filtered pose's NEES.

``agreement``: from recordings with a cross-check, the quality fixes binned by how far the
second cue's peak lay from them, with their error and NEES: how much a fix is worth when the
two cues disagree by so much (README "Where the two IPM cues disagree").

``closed-loop``: the localizer with its filter, as the node runs it: APE and NEES of the
published fixes and of the filtered pose, and the integrity states; ``--start-offset-m 80``
starts it 80 m off (the kidnapped robot) and reports the time to re-acquire.

Usage (validation worlds only: offroad seeds 107 and 130-139)::

    python bench/calibrate_covariance.py record --world /work/cache/trust/offroad-107 \
        --params config/localizer_ipm.yaml --out /work/cache/trust/rec/ipm-107.npz
    python bench/calibrate_covariance.py report /work/cache/trust/rec/ipm-*.npz
    python bench/calibrate_covariance.py agreement /work/cache/trust/rec/ipm-*.npz \
        --json bench/results/agreement-ipm-validation-DATE.json

NEES is computed here with :func:`nees` (pure numpy); ``bevrender evaluate`` reports the same
quantity for closed-loop runs.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
import sys
import time
from typing import Any, Iterator

import numpy as np

from bevrender_ros.filtering import FilterConfig
from bevrender_ros.geometry import SE2
from bevrender_ros.images import decode_any
from bevrender_ros.gates import passes_quality
from bevrender_ros.localizer import DEFAULT_INITIAL_SIGMAS
from bevrender_ros.world_folder import WorldFolder

#: 95 % quantile of the chi-square distribution with 2 degrees of freedom.
CHI2_95_2DOF = 5.991


def nees(errors: np.ndarray, covs: np.ndarray) -> np.ndarray:
    """Per-sample NEES ``e^T C^-1 e`` of ``(N, 2)`` errors under ``(N, 2, 2)`` covariances."""
    errors = np.asarray(errors, float)
    covs = np.asarray(covs, float)
    if errors.size == 0:
        return np.zeros(0)
    sol = np.linalg.solve(covs, errors[..., None])[..., 0]
    return np.einsum('ni,ni->n', errors, sol)


def nees_summary(values: np.ndarray) -> dict[str, float]:
    """Mean, median and share inside the 95 % bound of per-sample 2-DoF NEES values."""
    values = np.asarray(values, float)
    if values.size == 0:
        return {'n': 0, 'mean': math.nan, 'median': math.nan, 'inside_95': math.nan}
    return {'n': int(values.size), 'mean': float(values.mean()),
            'median': float(np.median(values)),
            'inside_95': float(np.mean(values <= CHI2_95_2DOF))}


# --- record ------------------------------------------------------------------------------------
def _settings(params: Path, world: Path, matcher: dict[str, Any] | None = None,
              use_filter: bool | None = False, use_dem: bool = True) -> Any:
    """The node's settings from ``params`` (matched as rcl does: ``/**`` or the node's own
    section) on ``world``'s map, calibration and DEM (if it has one and ``use_dem``);
    ``use_filter`` None keeps the file's."""
    from dataclasses import replace
    from bevrender_ros.evaluation.params_file import node_values
    from bevrender_ros.evaluation.runner import EvalSequence
    from bevrender_ros.params import settings_from_values
    values = {**node_values(params), **EvalSequence.from_world(world).file_values()}
    if not use_dem:
        values['dem_path'] = ''
    if use_filter is not None:
        values['use_filter'] = use_filter
    settings = settings_from_values(values)
    if matcher:
        settings = replace(settings, matcher=replace(settings.matcher, **matcher))
    return settings


def _anchored_frames(world: Path, loc: Any, max_frames: int | None = None,
                     start_offset_m: float = 0.0) -> Iterator[tuple[Any, SE2, SE2]]:
    """``(frame, truth, vio)`` for the frames of ``world`` that have ground truth
    (:func:`~bevrender_ros.evaluation.runner.anchored_frames`); the localizer is set to the
    truth at the first one, or ``start_offset_m`` ahead of it along the heading (a kidnapped
    start), with the operator's default sigmas either way."""
    from bevrender_ros.calibration import load_cameras
    from bevrender_ros.evaluation.runner import anchored_frames
    from bevrender_ros.recording import read_truth

    folder = WorldFolder(world)
    for _, frame, gt, vio, first in anchored_frames(
            folder.bag_path, load_cameras(folder.cameras_path), read_truth(folder.bag_path),
            max_frames):
        if first:
            loc.set_pose(gt @ SE2(start_offset_m, 0.0, 0.0), frame.odom_pose,
                         np.diag(np.square(DEFAULT_INITIAL_SIGMAS)))
        yield frame, gt, vio


def record(world: Path, params: Path, out: Path, max_frames: int | None = None,
           matcher: dict[str, Any] | None = None, use_dem: bool = True) -> None:
    """Run ``params``' localizer (filter off) over ``world`` and save the per-frame record."""
    from bevrender_ros.pipeline import build_localizer

    settings = _settings(params, world, matcher, use_dem=use_dem)
    loc, _ = build_localizer(settings)
    rows: dict[str, list[Any]] = {k: [] for k in (
        'stamp_ns', 'truth', 'odom', 'vio', 'peak', 'cov', 'score', 'psr', 'peak_ratio',
        'peak_ok', 'computed', 'cross_check_m')}
    t0 = time.perf_counter()
    for frame, gt, vio in _anchored_frames(world, loc, max_frames):
        images = [decode_any(msg) for msg in frame.images]
        res = loc.process_images(images, frame.stamp_ns, frame.odom_pose, tilt=frame.odom_tilt)
        m = res.match
        computed = m is not None and np.all(np.isfinite(m.covariance))
        rows['stamp_ns'].append(frame.stamp_ns)
        rows['truth'].append(gt.as_tuple())
        rows['odom'].append(frame.odom_pose.as_tuple())
        rows['vio'].append(vio.as_tuple())
        rows['peak'].append(m.pose.as_tuple() if m is not None else vio.as_tuple())
        rows['cov'].append(m.covariance if computed else np.full((2, 2), np.nan))
        rows['score'].append(m.score if m is not None else np.nan)
        rows['psr'].append(m.psr if m is not None else np.nan)
        rows['peak_ratio'].append(m.peak_ratio if m is not None else np.nan)
        rows['peak_ok'].append(bool(computed and passes_quality(m.reasons)))
        rows['computed'].append(bool(computed))
        rows['cross_check_m'].append(m.cross_check_m if m is not None else math.nan)
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez(out, **{k: np.asarray(v) for k, v in rows.items()},
             meta=json.dumps({'world': str(world), 'params': str(params),
                              'ground': 'terrain' if loc.terrain is not None else 'plane',
                              'fusion_frames': settings.matcher.fusion_frames,
                              'seconds': time.perf_counter() - t0}))
    print(f'{out}: {len(rows["stamp_ns"])} frames in {time.perf_counter() - t0:.0f} s')


#: A filtered pose farther than this from the truth while the state says 'localizing' (after
#: the initial pose's own state has changed once) is an integrity failure (m).
FALSE_LOCALIZING_M = 10.0


def network_trained_on(renderer: Any, world: Path) -> bool:
    """Whether the localizer's ``renderer`` is a network trained or validated on ``world``'s
    terrain (its preset and seed, or orthophoto and seed; the model's metadata, which the
    network renderer keeps), so that its figures there are not held out. False for IPM."""
    from bevrender_ros.training.data import training_world_names, world_name

    metadata = getattr(renderer, 'metadata', None)
    if not metadata:
        return False
    meta_world = WorldFolder(world).meta()
    return 'seed' in meta_world and world_name(meta_world) in training_world_names(metadata)


def closed_loop(world: Path, params: Path, max_frames: int | None = None,
                use_dem: bool = True, start_offset_m: float = 0.0) -> dict[str, Any]:
    """Run ``params``' localizer with its filter over ``world``: APE and NEES of the published
    fixes and the filtered pose against ground truth, the states, VIO alone beside it.

    With ``start_offset_m`` (a kidnapped start, e.g. 80 m ahead) also: the seconds from the
    first frame to the first ``lost -> localizing`` (None: not recovered), the error then, and
    the frames that claimed ``'localizing'`` with the filtered pose over
    :data:`FALSE_LOCALIZING_M` off once the initial state had changed."""
    from bevrender_ros.pipeline import build_localizer

    loc, _ = build_localizer(_settings(params, world, use_filter=None, use_dem=use_dem))
    trained_on = network_trained_on(loc.renderer, world)
    if trained_on:
        print(f'warning: {world.name}: the network was trained on this world (its model '
              'metadata names it): not held-out data for it', file=sys.stderr, flush=True)
    vio_e, filt_e, filt_n, fix_e, fix_n, states = [], [], [], [], [], []
    t0_ns, recovered_s, recovered_err, false_localizing, changed = None, None, None, 0, False
    for frame, gt, vio in _anchored_frames(world, loc, max_frames, start_offset_m):
        res = loc.process_images([decode_any(m) for m in frame.images], frame.stamp_ns,
                                 frame.odom_pose, tilt=frame.odom_tilt)
        vio_e.append(vio.distance_to(gt))
        e = np.array([res.filtered.x - gt.x, res.filtered.y - gt.y])
        filt_e.append(float(np.hypot(*e)))
        t0_ns = frame.stamp_ns if t0_ns is None else t0_ns
        changed = changed or bool(states and res.state != states[-1])
        if changed and res.state == 'localizing' and filt_e[-1] > FALSE_LOCALIZING_M:
            false_localizing += 1
        if recovered_s is None and res.state == 'localizing' and 'lost' in states:
            recovered_s, recovered_err = (frame.stamp_ns - t0_ns) * 1e-9, filt_e[-1]
        filt_n.append(float(nees(e[None], res.filtered_covariance[None, :2, :2])[0]))
        if res.fix is not None:
            fe = np.array([res.fix.x - gt.x, res.fix.y - gt.y])
            fix_e.append(float(np.hypot(*fe)))
            fix_n.append(float(nees(fe[None], res.fix_covariance[None, :2, :2])[0]))
        states.append(res.state)
    fe_arr = np.array(filt_e)
    return {'world': world.name, 'params': str(params),
            'ground': 'terrain' if loc.terrain is not None else 'base_link plane',
            'frames': len(filt_e),
            'vio_ape_m': float(np.mean(vio_e)), 'filtered_ape_m': float(fe_arr.mean()),
            'filtered_max_m': float(fe_arr.max()), 'filtered_nees': nees_summary(filt_n),
            'fixes': len(fix_e), 'fix_ape_m': float(np.mean(fix_e)) if fix_e else None,
            'fix_nees': nees_summary(fix_n),
            'states': {k: states.count(k) for k in sorted(set(states))},
            'network_trained_on_world': trained_on,
            'start_offset_m': start_offset_m, 'false_localizing_frames': false_localizing,
            **({'recovered_s': recovered_s, 'error_at_recovery_m': recovered_err}
               if start_offset_m else {})}


# --- report ------------------------------------------------------------------------------------
def load(path: Path) -> dict[str, np.ndarray]:
    """A recording as a dict of arrays (``meta`` parsed)."""
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    data['meta'] = json.loads(str(data['meta']))
    return data


def fix_errors(rec: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """``(N, 2)`` map-frame and vehicle-frame (forward, left) errors of the peaks (m)."""
    err = rec['peak'][:, :2] - rec['truth'][:, :2]
    yaw = rec['truth'][:, 2]
    c, s = np.cos(yaw), np.sin(yaw)
    fwd = c * err[:, 0] + s * err[:, 1]
    left = -s * err[:, 0] + c * err[:, 1]
    return err, np.column_stack([fwd, left])


def rescale(covs: np.ndarray, scale: float, min_sigma: float) -> np.ndarray:
    """``(N, 2, 2)`` covariances with standard deviations times ``scale`` and each principal
    standard deviation floored at ``min_sigma`` (m), as the matcher does."""
    vals, vecs = np.linalg.eigh(np.nan_to_num(covs, nan=1.0) * scale ** 2)
    vals = np.maximum(vals, min_sigma ** 2)
    out = np.einsum('nij,nj,nkj->nik', vecs, vals, vecs)
    out[~np.isfinite(covs).all(axis=(1, 2))] = np.nan
    return out


def replay(rec: dict[str, np.ndarray], filter_config: FilterConfig,
           supervisor_kw: dict[str, Any] | None = None, cov_scale: float = 1.0,
           min_sigma: float = 0.5) -> dict[str, Any]:
    """Replay the localizer's fix supervisor and filter over a recording's peaks.

    ``cov_scale`` rescales the recorded covariances (standard-deviation factor) before use.
    Returns the per-frame filtered poses, covariances and states.
    """
    from bevrender_ros.gates import prior_reasons
    from bevrender_ros.integrity import FixSupervisor
    from bevrender_ros.supervisor_config import SupervisorConfig
    from bevrender_ros.matcher_config import MatcherConfig
    matcher = MatcherConfig()
    kw = dict({'fusion_frames': rec['meta']['fusion_frames']}, **(supervisor_kw or {}))
    sup = FixSupervisor(filter_config, SupervisorConfig(**kw))
    t0 = SE2(*rec['truth'][0])
    o0 = SE2(*rec['odom'][0])
    sup.set_pose(t0, o0, np.diag(np.square(DEFAULT_INITIAL_SIGMAS)))
    filtered, covs, states, fused, reasons = [], [], [], [], []
    rec_cov = rescale(rec['cov'], cov_scale, min_sigma)
    last = None
    for i in range(len(rec['stamp_ns'])):
        odom = SE2(*rec['odom'][i])
        stamp = int(rec['stamp_ns'][i])
        dt = 0.0 if last is None else (stamp - last) * 1e-9
        last = stamp
        sup.predict(odom, dt)
        if rec['peak_ok'][i]:
            cov = rec_cov[i]
            fix = SE2(*rec['peak'][i])
            # The matcher's prior gates, against the closed loop's prior (off while lost).
            prior = sup.filter.map_pose(odom)
            lost = sup.search_m is not None
            bad = prior_reasons(fix, prior, cov, None if lost else
                                sup.filter.pose_covariance(odom), math.inf if lost else
                                matcher.max_jump_m, matcher.max_mahalanobis_sq)
            fused.append(sup.offer(fix, cov, odom, prior_ok=not bad))
        else:
            sup.no_fix()
            fused.append(False)
        if sup.state != (states[-1] if states else 'localizing'):
            reasons.append((i, sup.state, sup.reason))
        pose = sup.filter.map_pose(odom)
        filtered.append(pose.as_tuple())
        covs.append(sup.filter.pose_covariance(odom)[:2, :2])
        states.append(sup.state)
    return {'filtered': np.array(filtered), 'cov': np.array(covs), 'states': states,
            'fused': np.array(fused, bool), 'transitions': reasons}


def report(paths: list[Path], filter_config: FilterConfig, supervisor_kw: dict[str, Any],
           cov_scale: float, min_sigma: float = 0.5) -> dict[str, Any]:
    """Per recording: fix NEES and bias, replayed filtered APE / NEES; and the pooled fit."""
    out: dict[str, Any] = {'worlds': {}}
    pooled_nees = []
    for path in paths:
        rec = load(path)
        err, err_v = fix_errors(rec)
        cov = rescale(rec['cov'], cov_scale, min_sigma)
        rep = replay(rec, filter_config, supervisor_kw, cov_scale, min_sigma)
        ok = rep['fused']  # the published fixes
        n = nees(err[ok], cov[ok])
        pooled_nees.append(n)
        quality = rec['peak_ok']
        ferr = rep['filtered'][:, :2] - rec['truth'][:, :2]
        vio_err = np.hypot(*(rec['vio'][:, :2] - rec['truth'][:, :2]).T)
        fn = nees(ferr, rep['cov'])
        out['worlds'][path.stem] = {
            'frames': int(len(ok)), 'quality_fixes': int(quality.sum()),
            'quality_fix_err_median_m': float(np.median(np.hypot(*err[quality].T))),
            'fixes': int(ok.sum()),
            'fix_err_median_m': float(np.median(np.hypot(*err[ok].T))) if ok.any() else None,
            'fix_bias_fwd_left_m': err_v[ok].mean(axis=0).round(2).tolist() if ok.any() else None,
            'fix_nees': nees_summary(n),
            'vio_ape_m': float(vio_err.mean()),
            'filtered_ape_m': float(np.hypot(*ferr.T).mean()),
            'filtered_max_m': float(np.hypot(*ferr.T).max()),
            'filtered_nees': nees_summary(fn),
            'states': {s: rep['states'].count(s) for s in set(rep['states'])},
            'transitions': rep['transitions'][:12],
        }
    alln = np.concatenate(pooled_nees) if pooled_nees else np.zeros(0)
    out['pooled_fix_nees'] = nees_summary(alln)
    # The scale that brings the accepted fixes' median NEES to the chi-square(2) median
    # (1.386): robust against the heavy tail that the gates and the supervisor must catch.
    if alln.size:
        out['cov_scale_for_median'] = float(cov_scale * math.sqrt(np.median(alln) / 1.386))
    return out


#: Upper edges of the bins of :func:`agreement` (m): how far the cross-check cue's peak lay.
AGREEMENT_BINS_M = (0.3, 0.5, 1.0, 1.5, 3.0, math.inf)


def agreement(paths: list[Path], bins_m: tuple[float, ...] = AGREEMENT_BINS_M
              ) -> dict[str, Any]:
    """Per recording: the fixes that passed the per-frame quality gates (and so were
    cross-checked), binned by how far the cross-check cue's peak lay from them
    (``cross_check_m``, m; ``bins_m`` their upper edges): their count, median error against
    the truth (m), share more than 2 m off and NEES under their own covariance. With
    ``cross_check_refine`` the recorded peak is the refined one where it passed."""
    out: dict[str, Any] = {}
    for path in paths:
        rec = load(path)
        if 'cross_check_m' not in rec:
            raise SystemExit(f'{path}: recorded before cross_check_m was kept; record it again')
        err_xy = fix_errors(rec)[0]
        err = np.hypot(*err_xy.T)
        dist = rec['cross_check_m']
        checked = np.isfinite(dist)  # the check runs on fixes that passed the quality gates
        rows = []
        lower = 0.0
        for upper in bins_m:
            sel = checked & (dist >= lower) & (dist < upper)
            n = nees(err_xy[sel], rec['cov'][sel])
            rows.append({'from_m': lower, 'to_m': upper, 'fixes': int(sel.sum()),
                         'err_median_m': float(np.median(err[sel])) if sel.any() else None,
                         'over_2m': float(np.mean(err[sel] > 2.0)) if sel.any() else None,
                         'nees_mean': float(n.mean()) if n.size else None})
            lower = upper
        out[path.stem] = {'checked': int(checked.sum()), 'bins': rows}
    return out


def _print_agreement(result: dict[str, Any]) -> None:
    for name, world in result.items():
        print(f'{name}: {world["checked"]} cross-checked quality fixes')
        for row in world['bins']:
            if row['fixes']:
                print(f'  second cue {row["from_m"]:.1f}-{row["to_m"]:.1f} m: '
                      f'{row["fixes"]:4d} fixes, error median {row["err_median_m"]:.2f} m, '
                      f'{100 * row["over_2m"]:3.0f} % over 2 m, NEES {row["nees_mean"]:.1f}')


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    sub = ap.add_subparsers(dest='cmd', required=True)
    r = sub.add_parser('record')
    r.add_argument('--world', type=Path, required=True)
    r.add_argument('--params', type=Path, required=True)
    r.add_argument('--out', type=Path, required=True)
    r.add_argument('--max-frames', type=int)
    r.add_argument('--matcher', type=json.loads, default={},
                   help='MatcherConfig overrides as JSON (e.g. a covariance model to study)')
    c = sub.add_parser('closed-loop')
    c.add_argument('--world', type=Path, required=True, action='append')
    c.add_argument('--params', type=Path, required=True)
    c.add_argument('--max-frames', type=int)
    c.add_argument('--json', type=Path)
    c.add_argument('--start-offset-m', type=float, default=0.0,
                   help='start this far ahead of the truth along the heading (a kidnapped '
                        'start: also reports the time to lost -> localizing)')
    for sub_parser in (r, c):
        sub_parser.add_argument('--no-dem', action='store_true',
                                help="project onto the base_link plane although the world "
                                     'has a DEM (dem.tif)')
    p = sub.add_parser('report')
    p.add_argument('recordings', type=Path, nargs='+')
    p.add_argument('--cov-scale', type=float, default=1.0,
                   help='extra factor on the recorded standard deviations')
    p.add_argument('--min-sigma', type=float, default=0.5,
                   help='floor of the principal standard deviations (m)')
    p.add_argument('--filter', type=json.loads, default={},
                   help='FilterConfig overrides as JSON')
    p.add_argument('--supervisor', type=json.loads, default={},
                   help='SupervisorConfig overrides as JSON')
    p.add_argument('--json', type=Path)
    a = sub.add_parser('agreement', help='fix errors binned by how far the cross-check cue '
                                         "put the vehicle (recordings with cross_check_m > 0)")
    a.add_argument('recordings', type=Path, nargs='+')
    a.add_argument('--json', type=Path)
    args = ap.parse_args(argv)
    if args.cmd == 'record':
        record(args.world, args.params, args.out, args.max_frames, args.matcher,
               not args.no_dem)
        return 0
    if args.cmd == 'closed-loop':
        runs = []
        for world in args.world:
            runs.append(closed_loop(world, args.params, args.max_frames, not args.no_dem,
                                    args.start_offset_m))
            print(json.dumps(runs[-1]), flush=True)
        if args.json:
            args.json.write_text(json.dumps(runs, indent=1) + '\n')
        return 0
    if args.cmd == 'agreement':
        result = agreement(args.recordings)
        _print_agreement(result)
        if args.json:
            from bevrender_ros.provenance import provenance
            table = {'provenance': provenance(),
                     'recordings': {p.stem: load(p)['meta'] for p in args.recordings},
                     'worlds': result}
            args.json.write_text(json.dumps(table, indent=1) + '\n')
        return 0
    result = report(args.recordings, FilterConfig(**args.filter), args.supervisor,
                    args.cov_scale, args.min_sigma)
    text = json.dumps(result, indent=1)
    print(text)
    if args.json:
        args.json.write_text(text + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
