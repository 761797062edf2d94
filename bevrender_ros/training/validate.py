"""Validation by what matters: NCC position error and match rate of the rendered BEV.

Two numbers per validation:

* ``val_loss``: the training loss on a fixed subset of held-out window samples.
* NCC: each held-out sequence is run frame by frame through :class:`ModelRenderer` (the node's
  recurrent loop: one step per frame, VIO motions), and every ``match_every``-th render is
  matched with the project's :class:`~bevrender_ros.registration.MapMatcher` around the VIO
  prior (``T_map_odom`` fixed from the truth at the first frame, then VIO alone, as in
  ``bevrender evaluate --no-filter``). The error is the NCC peak's distance to the truth
  (the paper's per-frame APE, before any gating); a template the matcher refuses (e.g. a
  featureless render) counts as a miss. Match rate = share of matched frames with error < 10 m.
"""

from __future__ import annotations

import math
import time
from typing import Any, Callable, Sequence

import numpy as np
import torch
from torch import nn

from bevrender_ros.geometry import BevGeometry, SE2
from bevrender_ros.images import LUMA_WEIGHTS
from bevrender_ros.map_loading import load_map
from bevrender_ros.maps import GeoMap
from bevrender_ros.matcher_config import MatcherConfig
from bevrender_ros.model.renderer import ModelRenderer
from bevrender_ros.registration import MapMatcher
from bevrender_ros.training.augment import normalize_uint8
from bevrender_ros.training.cache import SequenceCache
from bevrender_ros.training.dataset import WindowDataset

MATCH_THRESHOLD_M = 10.0


def masked_loss(out: torch.Tensor, label: torch.Tensor, valid: torch.Tensor, kind: str,
                ncc_weight: float = 0.0) -> torch.Tensor:
    """Mean L1 / MSE over valid label pixels, plus ``ncc_weight * (1 - gray NCC)``.

    ``out``, ``label``: (..., 3, S, S) in [0, 1]; ``valid``: (..., S, S) bool (any leading
    dims, e.g. (B,) or (B, T)).

    The NCC term is the one the matcher scores with (zero-mean normalised correlation of the
    gray images over the valid pixels, per image, averaged): it is blind to the mean colour and
    contrast that dominate L1, so it pushes the render towards the map's structure.
    """
    out = out.reshape(-1, *out.shape[-3:])
    label = label.reshape(-1, *label.shape[-3:])
    w = valid.reshape(-1, 1, *valid.shape[-2:]).to(out.dtype)
    diff = out - label
    err = diff.abs() if kind == 'l1' else diff * diff
    loss = (err * w).sum() / (w.sum() * err.shape[1]).clamp_min(1.0)
    if ncc_weight > 0:
        loss = loss + ncc_weight * (1.0 - masked_gray_ncc(out, label, w).mean())
    return loss


def masked_gray_ncc(a: torch.Tensor, b: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Per-image NCC of the gray versions of ``a``, ``b`` (N, 3, S, S) over weights w (N, 1, S, S).

    Returns (N,) in [-1, 1]; an image with no valid pixel or a constant image scores 0.
    """
    luma = torch.tensor(LUMA_WEIGHTS, dtype=a.dtype, device=a.device).view(1, 3, 1, 1)
    ga, gb = (a * luma).sum(1, keepdim=True), (b * luma).sum(1, keepdim=True)
    n = w.sum(dim=(1, 2, 3)).clamp_min(1.0)

    def centred(g: torch.Tensor) -> torch.Tensor:
        mean = (g * w).sum(dim=(1, 2, 3)) / n
        return (g - mean.view(-1, 1, 1, 1)) * w
    ca, cb = centred(ga), centred(gb)
    cov = (ca * cb).sum(dim=(1, 2, 3))
    var = (ca * ca).sum(dim=(1, 2, 3)) * (cb * cb).sum(dim=(1, 2, 3))
    return cov / (var + 1e-12).sqrt()


def val_loss(model: nn.Module, dataset: WindowDataset, samples: int, batch: int, kind: str,
             normalize: Callable[[torch.Tensor], torch.Tensor], ncc_weight: float = 0.0
             ) -> float:
    """Mean loss over ``samples`` evenly spaced validation samples (fixed across calls)."""
    if len(dataset) == 0 or samples <= 0:
        return float('nan')
    idx = np.unique(np.linspace(0, len(dataset) - 1, min(samples, len(dataset))).astype(int))
    total, count = 0.0, 0
    was_training = model.training
    model.eval()
    with torch.inference_mode():
        for k in range(0, len(idx), batch):
            items = [dataset[int(j)] for j in idx[k:k + batch]]
            images = normalize(torch.stack([it['images'] for it in items]))
            motions = torch.stack([it['motions'] for it in items])
            label = torch.stack([it['label'] for it in items])
            valid = torch.stack([it['valid'] for it in items])
            loss = masked_loss(model(images, motions), label, valid, kind, ncc_weight)
            total += float(loss) * len(items)
            count += len(items)
    model.train(was_training)
    return total / max(count, 1)


def validation_entry(model: nn.Module, dataset: WindowDataset,
                     validator: NccValidator | None, input_size: tuple[int, int], samples: int,
                     batch: int, kind: str, ncc_weight: float, step: int, elapsed_s: float
                     ) -> dict[str, Any]:
    """One validation of a run: ``{'step', 'elapsed_s', 'val_loss', ['ncc'], 'val_s'}``.

    ``val_loss`` over ``samples`` held-out windows (:func:`val_loss`), ``ncc`` from the
    validator when there is one (:meth:`NccValidator.run`); ``elapsed_s`` (training time so
    far) and ``val_s`` (this validation's wall time) in s, rounded to 0.1 s.
    """
    entry: dict[str, Any] = {'step': step, 'elapsed_s': round(elapsed_s, 1)}
    t0 = time.perf_counter()
    entry['val_loss'] = val_loss(model, dataset, samples, batch, kind, normalize_uint8,
                                 ncc_weight)
    if validator is not None:
        entry['ncc'] = validator.run(model, input_size)
    entry['val_s'] = round(time.perf_counter() - t0, 1)
    return entry


def is_best(entry: dict[str, Any], history: list[dict[str, Any]]) -> bool:
    """Whether ``entry`` is at least as good as every entry of ``history``.

    Better = higher NCC match rate, then lower validation loss (NaN counts as worst).
    """
    def key(e: dict[str, Any]) -> tuple[float, float]:
        rate = float(e.get('ncc', {}).get('match_rate', -1.0))
        loss = float(e.get('val_loss', math.inf))
        return (rate if rate == rate else -1.0, -loss if loss == loss else -math.inf)
    return all(key(entry) >= key(e) for e in history)


class NccValidator:
    """Recurrent render + NCC against the map over held-out sequences (maps loaded once)."""

    def __init__(self, caches: Sequence[SequenceCache], map_paths: Sequence[str],
                 geometry: BevGeometry, search_m: float = 100.0, max_frames: int = 200,
                 match_every: int = 2) -> None:
        self.caches = list(caches)
        self.geometry = geometry
        self.max_frames = int(max_frames)
        self.match_every = max(1, int(match_every))
        self._maps: list[GeoMap] = [load_map(p) for p in map_paths]
        self._matchers = [MapMatcher(m, MatcherConfig(search_m=search_m), geometry)
                          for m in self._maps]

    def run(self, model: nn.Module, input_size: tuple[int, int]) -> dict[str, Any]:
        """Errors per sequence and overall: ``{'mean_m', 'median_m', 'match_rate', ...}``."""
        was_training = model.training
        model.eval()
        per_seq: dict[str, Any] = {}
        all_err: list[float] = []
        for cache, matcher in zip(self.caches, self._matchers):
            views = int(cache.images.shape[1])
            renderer = ModelRenderer(model, self.geometry, input_size, views, threads=None)
            correction = SE2(*cache.truth[0]) @ SE2(*cache.odom[0]).inverse()
            errors: list[float] = []
            for i in range(min(len(cache), self.max_frames)):
                odom = SE2(*map(float, cache.odom[i]))
                bev, valid = renderer.render_prepared(cache.images[i], odom,
                                                      int(cache.stamps[i]))
                if i % self.match_every:
                    continue
                result = matcher.register(bev, valid, correction @ odom,
                                          self.geometry.map_resolution)
                truth = SE2(*map(float, cache.truth[i]))
                ok = np.isfinite(result.score)
                errors.append(result.pose.distance_to(truth) if ok else float('inf'))
            all_err += errors
            per_seq[cache.name] = _stats(errors)
        model.train(was_training)
        out = _stats(all_err)
        out['sequences'] = per_seq
        return out


def _stats(errors: Sequence[float]) -> dict[str, Any]:
    e = np.asarray(errors, dtype=float)
    finite = e[np.isfinite(e)]
    return {'frames': int(e.size),
            'match_rate': float(np.mean(e < MATCH_THRESHOLD_M)) if e.size else float('nan'),
            'mean_m': float(finite.mean()) if finite.size else float('nan'),
            'median_m': float(np.median(finite)) if finite.size else float('nan'),
            'refused': int(e.size - finite.size)}
