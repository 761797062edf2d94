"""The model card (``models/NAME.md``): ``bevrender export --card`` or ``bevrender card``.

Generated from the exported model's metadata (data, steps, wall time, hardware, validation
curve: the training summary of :func:`bevrender_ros.training.cli.training_summary`) and, when
given, a ``bevrender evaluate --json`` result; hand-written notes go below the marker line and
are kept when the card is regenerated. Models exported before the metadata carried the
validation curve keep the curve section of their existing card.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

MARKER = '<!-- notes below this line are kept when the card is regenerated -->'


def _fmt(value: Any, spec: str = '.2f') -> str:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return '-'
    return '-' if v != v else format(v, spec)


def validation_table(history: list[dict[str, Any]]) -> list[str]:
    """Markdown table of the validation curve."""
    lines = ['| step | wall time (min) | val loss | NCC match < 10 m | mean APE (m) | '
             'median APE (m) | refused |', '|---|---|---|---|---|---|---|']
    for e in history:
        n = e.get('ncc', {})
        lines.append(f'| {e["step"]} | {_fmt(e.get("elapsed_s", 0) / 60, ".1f")} | '
                     f'{_fmt(e.get("val_loss"), ".4f")} | '
                     f'{_fmt(100 * n["match_rate"], ".1f") if "match_rate" in n else "-"} % | '
                     f'{_fmt(n.get("mean_m"), ".1f")} | {_fmt(n.get("median_m"), ".1f")} | '
                     f'{n.get("refused", "-")}/{n.get("frames", "-")} |')
    return lines


def evaluation_table(evaluation: dict[str, Any]) -> list[str]:
    """Markdown table from ``bevrender evaluate --json`` output (per sequence and method)."""
    lines = ['| sequence | method | frames | fixes | fix APE mean ± std (m) | match % (fix) | '
             'peak match % | filtered APE (m) | ms/frame |',
             '|---|---|---|---|---|---|---|---|---|']
    seqs = evaluation.get('sequences', evaluation)
    for seq, methods in seqs.items():
        if not isinstance(methods, dict):
            continue
        for method, s in methods.items():
            if not isinstance(s, dict) or 'fix' not in s:
                continue
            fix, peak, filt = s['fix'], s.get('peak', {}), s.get('filtered', {})
            lines.append(
                f'| {seq} | {method} | {s.get("frames")} | {s.get("fixes")} | '
                f'{_fmt(fix.get("mean_m"))} ± {_fmt(fix.get("std_m"))} | '
                f'{_fmt(100 * fix.get("match_rate", float("nan")), ".1f")} | '
                f'{_fmt(100 * peak.get("match_rate", float("nan")), ".1f")} | '
                f'{_fmt(filt.get("mean_m"))} | {_fmt(s.get("ms_per_frame_median"), ".1f")} |')
    return lines


CURVE_HEADING = ('## Validation curve (held-out sequences, recurrent node loop, NCC around the '
                 'VIO prior, peak error)')


def orthophoto_table(worlds: list[dict[str, Any]]) -> list[str]:
    """The real orthophotos of the training worlds (``{map_image: NAME, ...}`` specs) with
    their source and licence from ``data/orthophotos/SOURCES.yaml``; empty without any."""
    from bevrender_ros.sim.orthophotos import CorpusError, image_entry
    names = sorted({str(w['map_image']) for w in worlds if w.get('map_image')})
    if not names:
        return []
    lines = ['| orthophoto | worlds | area | origin | package | licence |',
             '|---|---|---|---|---|---|']
    for name in names:
        seeds = ', '.join(str(w['seed']) for w in worlds if w.get('map_image') == name)
        try:
            e = image_entry(name)
        except CorpusError:
            lines.append(f'| {name} | seeds {seeds} | - | not in the corpus | - | - |')
            continue
        pkg = e.get('package', {})
        lines.append(f'| {name} | seeds {seeds} | {e.get("area", "-")} | '
                     f'{" ".join(str(e.get("origin", "-")).split())} | '
                     f'{pkg.get("registry")}: {pkg.get("name")} {pkg.get("version")} | '
                     f'{" ".join(str(e.get("licence", "-")).split())} |')
    return lines


def _existing_curve(text: str) -> list[str] | None:
    """The validation-curve section's lines of an existing card (without its heading)."""
    if CURVE_HEADING not in text:
        return None
    body = text.split(CURVE_HEADING, 1)[1].split('\n## ', 1)[0].split(MARKER, 1)[0]
    return body.strip('\n').splitlines()


def write_card(card: Path, model_path: Path, meta: dict[str, Any],
               evaluations: list[dict[str, Any]] | None = None,
               command: str | None = None) -> None:
    """Write (or regenerate) the model card of an exported model from its metadata and
    ``bevrender evaluate --json`` results (one table each, under its settings).

    The notes below :data:`MARKER` are kept; so is the validation curve when the metadata has
    none (models exported before it carried ``training.history``).
    """
    old = card.read_text() if card.is_file() else ''
    training = meta.get('training', {})
    data = training.get('data', {})
    hw = training.get('hardware', {})
    geo = meta['geometry']
    mc = meta['model_config']
    lines = [
        f'# Model card: `{model_path.name}`', '',
        'BEVRender network (paper structure, reference bugs fixed) exported by '
        '`bevrender export`; loaded by the node and `bevrender evaluate --method bevrender`.', '',
        '## Model', '',
        f'- parameters: {meta["parameters"]:,}; file {model_path.stat().st_size / 1e6:.1f} MB; '
        f'git {meta.get("git_revision")}',
        f'- attention: `{mc["attention"]}`; BEV grid {geo["cells_l"]} x {geo["cells_w"]} x '
        f'{geo["cells_h"]} cells of {geo["cell_size_m"]} m '
        f'({geo["cells_l"] * geo["cell_size_m"]:.1f} m); render {geo["render_size"]} px at '
        f'{geo["map_resolution"]} m/px ({geo["render_size"] * geo["map_resolution"]:.1f} m)',
        f'- input: {meta["input"]["views"]} views of {meta["input"]["width"]} x '
        f'{meta["input"]["height"]} px, RGB, ImageNet normalisation; rig: '
        + ', '.join(f'{c["name"]} {c["width"]}x{c["height"]}' for c in meta['cameras']), '',
        '## Training', '',
    ]
    if command:
        lines += ['Reproduce with:', '', '```', command, '```', '']
    seqs = data.get('sequences', [])
    lines += [
        f'- steps: {training.get("steps")}, batch {training.get("batch_size")} x '
        f'{training.get("world_size")} rank(s); wall time '
        f'{_fmt(float(training.get("wall_time_s", 0)) / 60, ".1f")} min',
        f'- optimiser: AdamW {training.get("optimizer")}',
        f'- hardware: {hw.get("cpu")}, {hw.get("cores")} cores (shared), torch {hw.get("torch")}, '
        f'{hw.get("threads")} thread(s)',
        f'- samples: {data.get("train_samples")} training windows, {data.get("val_samples")} '
        f'validation windows; sampling {data.get("sample")}',
        '', '| sequence | frames | duration (s) | train frames | val frames |',
        '|---|---|---|---|---|']
    lines += [f'| {s["name"]} | {s["frames"]} | {_fmt(s["duration_s"], ".0f")} | '
              f'{s["train_frames"]} | {s["val_frames"]} |' for s in seqs]
    orthophotos = orthophoto_table(data.get('worlds', []))
    if orthophotos:
        lines += ['', '### Real orthophotos trained on', ''] + orthophotos
    lines += ['', CURVE_HEADING, '']
    kept = None if 'history' in training else _existing_curve(old)
    lines += kept if kept is not None else validation_table(training.get('history', []))
    if evaluations:
        lines += ['', '## Held-out evaluation (`bevrender evaluate`)']
    for evaluation in evaluations or []:
        lines += ['']
        settings = {k: evaluation[k] for k in ('search_m', 'filter') if k in evaluation}
        settings.update(evaluation.get('matcher', {}))
        if settings:
            lines += ['Settings: ' + ', '.join(f'`{k}` {v}' for k, v in settings.items()), '']
        lines += evaluation_table(evaluation)
    text = '\n'.join(lines) + '\n\n' + MARKER + '\n'
    if MARKER in old:
        text += old.split(MARKER, 1)[1].lstrip('\n')
    card.write_text(text)
