"""TorchScript export of the recurrent model and its safe, checked loading.

The exported file is a TorchScript archive (``torch.jit.save``) of the whole
:class:`~bevrender_ros.model.network.BevRenderNet` in eval mode, with the methods
``init_state(batch)``, ``step(images, state, motion)``, ``render(state)`` and ``forward``, plus
``metadata.json`` in ``_extra_files``::

    format: 'bevrender_ros.torchscript', format_version: 1
    geometry: BevGeometry.to_dict()           cameras: calibration.cameras_to_dict(rig)
    input: {width, height, views, channel_order, scale, mean, std, resize}
    model_config: BevRenderConfig.to_dict()    parameters: total count
    git_revision, ... and whatever the caller adds (training data summary, metrics)

Loading only ever goes through ``torch.jit.load`` on the given path: it runs TorchScript code
and never unpickles arbitrary Python objects. Training checkpoints (``torch.save``) are a
different thing and are loaded elsewhere with ``weights_only=True``.
"""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path
import subprocess
from typing import Any, Sequence
import warnings
import zipfile

import numpy as np
import torch

from bevrender_ros.calibration import cameras_to_dict
from bevrender_ros.errors import ModelLoadError
from bevrender_ros.geometry import BevGeometry, PinholeCamera
from bevrender_ros.model.network import BevRenderNet
from bevrender_ros.model.preprocess import normalisation_dict

METADATA_FILE = 'metadata.json'
FORMAT = 'bevrender_ros.torchscript'
FORMAT_VERSION = 1
_RESERVED = ('format', 'format_version', 'geometry', 'cameras', 'input', 'model_config',
             'parameters')


def git_revision(path: str | Path | None = None) -> str:
    """``git describe --always --dirty`` of the package checkout, or ``'unknown'``."""
    where = Path(__file__).resolve().parent if path is None else Path(path)
    try:
        out = subprocess.run(['git', 'describe', '--always', '--dirty', '--abbrev=12'],
                             cwd=where, capture_output=True, text=True, timeout=5, check=True)
    except (OSError, subprocess.SubprocessError):
        return 'unknown'
    return out.stdout.strip() or 'unknown'


def script_model(model: BevRenderNet) -> torch.jit.ScriptModule:
    """``torch.jit.script`` an eval-mode CPU copy of ``model`` (``model`` itself is untouched)."""
    clone = copy.deepcopy(model).cpu().eval()
    with warnings.catch_warnings():
        # torch.jit.script is deprecated in favour of torch.export, but an ExportedProgram has one
        # entry point, while the node needs init_state/step/render of one module plus the
        # metadata in _extra_files; TorchScript gives both and loads without the Python code.
        warnings.simplefilter('ignore', DeprecationWarning)
        return torch.jit.script(clone)


def build_metadata(model: BevRenderNet, metadata: dict[str, Any] | None = None
                   ) -> dict[str, Any]:
    """Return the metadata stored with an export: the model's description + the caller's."""
    extra = dict(metadata or {})
    clash = sorted(k for k in _RESERVED if k in extra)
    if clash:
        raise ValueError(f'metadata keys {clash} are filled in from the model itself')
    meta: dict[str, Any] = {
        'format': FORMAT,
        'format_version': FORMAT_VERSION,
        'geometry': model.geometry.to_dict(),
        'cameras': cameras_to_dict(model.cameras),
        'input': {'width': model.input_width, 'height': model.input_height,
                  'views': model.num_views, **normalisation_dict()},
        'model_config': model.config.to_dict(),
        'parameters': int(sum(p.numel() for p in model.parameters())),
    }
    extra.setdefault('git_revision', git_revision())
    meta.update(extra)
    return meta


def export_torchscript(model: BevRenderNet, path: str | Path,
                       metadata: dict[str, Any] | None = None) -> dict[str, Any]:
    """Write ``model`` as a TorchScript file with ``metadata.json``; returns the metadata.

    Args:
        model: the network (any mode/device; an eval-mode CPU copy is exported).
        path: output file (parent folders are created).
        metadata: JSON-serialisable extras, e.g. ``{'training': {...}, 'git_revision': ...}``.
            Keys describing the model itself (geometry, cameras, input, ...) are filled in here.
    """
    meta = build_metadata(model, metadata)
    text = json.dumps(meta, indent=2, sort_keys=True)
    scripted = script_model(model)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + '.tmp')
    scripted.save(str(tmp), _extra_files={METADATA_FILE: text})
    tmp.replace(path)        # never leave a half-written model under the real name
    return meta


def _close(a: Any, b: Any, atol: float) -> tuple[bool, float]:
    x = np.asarray(a, dtype=float)
    y = np.asarray(b, dtype=float)
    if x.shape != y.shape:
        return False, math.inf
    diff = float(np.max(np.abs(x - y))) if x.size else 0.0
    return diff <= atol, diff


def camera_differences(stored: Sequence[dict[str, Any]], expected: Sequence[PinholeCamera],
                       k_atol: float = 1e-3, t_atol: float = 1e-5) -> list[str]:
    """Differences between stored ``cameras_to_dict`` data and a rig, as readable strings.

    Args:
        stored: the model's camera list (metadata).
        expected: the rig the caller runs with.
        k_atol: tolerance on K entries (pixels).
        t_atol: tolerance on ``T_base_cam`` entries (rotation entries and metres).
    """
    want = cameras_to_dict(list(expected))
    names_s = [str(c.get('name')) for c in stored]
    names_w = [c['name'] for c in want]
    if names_s != names_w:
        return [f'camera names/order: model has {names_s}, expected {names_w}']
    diffs = []
    for s, w in zip(stored, want):
        name = w['name']
        if (s.get('width'), s.get('height')) != (w['width'], w['height']):
            diffs.append(f'camera {name!r} size: model {s.get("width")}x{s.get("height")}, '
                         f'expected {w["width"]}x{w["height"]}')
        ok, diff = _close(s.get('K', []), w['K'], k_atol)
        if not ok:
            diffs.append(f'camera {name!r} K: max |difference| {diff:.6g} > {k_atol:g} px')
        ok, diff = _close(s.get('T_base_cam', []), w['T_base_cam'], t_atol)
        if not ok:
            diffs.append(f'camera {name!r} T_base_cam: max |difference| {diff:.6g} > '
                         f'{t_atol:g}')
    return diffs


def is_exported_model(path: str | Path) -> bool:
    """Whether ``path`` is a TorchScript archive with this package's metadata (no checkpoint)."""
    path = Path(path)
    if not (path.is_file() and zipfile.is_zipfile(path)):
        return False
    with zipfile.ZipFile(path) as archive:
        return any(name.endswith(f'/extra/{METADATA_FILE}') for name in archive.namelist())


def load_exported(path: str | Path, expected_geometry: BevGeometry | None = None,
                  expected_cameras: Sequence[PinholeCamera] | None = None,
                  k_atol: float = 1e-3, t_atol: float = 1e-5
                  ) -> tuple[torch.jit.ScriptModule, dict[str, Any]]:
    """Load an exported model on the CPU and check it fits the running system.

    Args:
        path: the TorchScript file.
        expected_geometry: the BEV geometry the caller uses (None: not checked).
        expected_cameras: the rig the caller uses, in input order (None: not checked).
        k_atol, t_atol: tolerances of the camera comparison (see :func:`camera_differences`).

    Returns:
        ``(module, metadata)``; the module is in eval mode.

    Raises:
        ModelLoadError: missing or unreadable file, not TorchScript, no or bad metadata, or a
            geometry / camera mismatch (the message names every differing field).
    """
    path = Path(path)
    if not path.is_file():
        raise ModelLoadError(f'{path}: model file does not exist')
    if not zipfile.is_zipfile(path):
        raise ModelLoadError(f'{path}: not a TorchScript archive (not a zip file; truncated?)')
    extra = {METADATA_FILE: ''}
    try:
        with warnings.catch_warnings():
            warnings.simplefilter('ignore', DeprecationWarning)    # see script_model
            module = torch.jit.load(str(path), map_location='cpu', _extra_files=extra)
    except (RuntimeError, ValueError, OSError, zipfile.BadZipFile) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ModelLoadError(f'{path}: not a loadable TorchScript model (truncated, or a '
                             f'plain checkpoint?): {first}') from None
    raw = extra[METADATA_FILE]
    if not raw:
        raise ModelLoadError(f'{path}: no {METADATA_FILE} in the model (not exported by '
                             'bevrender_ros.model.export)')
    try:
        meta = json.loads(raw)
    except (ValueError, UnicodeDecodeError) as exc:
        raise ModelLoadError(f'{path}: {METADATA_FILE} is not valid JSON ({exc})') from None
    if not isinstance(meta, dict) or meta.get('format') != FORMAT:
        raise ModelLoadError(f'{path}: {METADATA_FILE} is not {FORMAT} metadata')
    if int(meta.get('format_version', -1)) > FORMAT_VERSION:
        raise ModelLoadError(f'{path}: format version {meta.get("format_version")} is newer '
                             f'than this package reads ({FORMAT_VERSION})')
    for method in ('init_state', 'step', 'render'):
        if not hasattr(module, method):
            raise ModelLoadError(f'{path}: TorchScript module has no {method}()')
    problems: list[str] = []
    if expected_geometry is not None:
        try:
            stored = BevGeometry.from_dict(meta.get('geometry', {}))
        except (TypeError, ValueError) as exc:
            raise ModelLoadError(f'{path}: bad geometry in metadata ({exc})') from None
        problems += [f'geometry {d}' for d in stored.differences(expected_geometry)]
    if expected_cameras is not None:
        problems += camera_differences(meta.get('cameras', []), expected_cameras, k_atol,
                                       t_atol)
    if problems:
        raise ModelLoadError(f'{path}: model does not match the running system (model vs '
                             f'expected): ' + '; '.join(problems))
    module.eval()
    return module, meta
