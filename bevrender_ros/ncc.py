"""Masked normalised cross-correlation (NCC) of a template over a search image.

The NCC core of :mod:`bevrender_ros.registration`: exact masked NCC computed with FFT
correlations (``backend='fft'``, default): numerator ``corr(I, m * (T - mean_m T))`` and the image
window statistics ``corr(I, m)``, ``corr(I^2, m)``; when the mask is a full rectangle the window
statistics come from box filters instead. The search image's spectra and window statistics are
computed once per frame (:class:`SearchImage`) and shared by every template matched against it.
``backend='opencv'`` runs ``cv2.matchTemplate`` (with its ``mask`` argument when needed) and
serves as the reference. ``method``: ``'ccoeff_normed'`` (zero-mean NCC, ``TM_CCOEFF_NORMED``)
or ``'ccorr_normed'`` (``TM_CCORR_NORMED``, the paper's).

Search pixels outside the map are filled with the valid mean, and any placement whose template
touches them scores ``-inf``, so an edge of the map never produces a peak.

Surfaces are indexed ``(row, col)``: entry ``[y, x]`` places the template's top-left pixel on
search pixel ``(x, y)``.
"""

from __future__ import annotations

from collections import OrderedDict
import math
from typing import Any, Callable

import cv2
import numpy as np
import scipy.fft

#: Matching methods: the zero-mean NCC (``TM_CCOEFF_NORMED``) and the paper's ``TM_CCORR_NORMED``.
METHODS = ('ccoeff_normed', 'ccorr_normed')
#: NCC implementations: own masked FFT correlation, or ``cv2.matchTemplate``.
BACKENDS = ('fft', 'opencv')

_CV_METHOD = {'ccoeff_normed': cv2.TM_CCOEFF_NORMED, 'ccorr_normed': cv2.TM_CCORR_NORMED}

#: ``mask_spectrum(mask, fft_shape) -> (conjugate spectrum, pixel count)`` of a template mask.
MaskSpectrum = Callable[[np.ndarray, tuple[int, int]], tuple[np.ndarray, float]]


class MaskSpectra:
    """LRU cache of template-mask spectra (the BEV mask rarely changes; yaw candidates repeat).

    Args:
        size: masks kept.
        fft_workers: threads for ``scipy.fft``.
    """

    def __init__(self, size: int = 4, fft_workers: int = 1) -> None:
        self.size, self.fft_workers = int(size), fft_workers
        self._cache: OrderedDict[tuple, tuple[np.ndarray, float]] = OrderedDict()

    def __call__(self, mask: np.ndarray, fft_shape: tuple[int, int]
                 ) -> tuple[np.ndarray, float]:
        """Return the conjugate spectrum of ``mask`` at ``fft_shape`` and its pixel count."""
        key = (fft_shape, mask.shape, np.packbits(mask).tobytes())
        hit = self._cache.get(key)
        if hit is not None:
            self._cache.move_to_end(key)
            return hit
        spec = np.conj(scipy.fft.rfft2(mask.astype(np.float32), s=fft_shape,
                                       workers=self.fft_workers))
        value = (spec, float(mask.sum()))
        self._cache[key] = value
        while len(self._cache) > self.size:
            self._cache.popitem(last=False)
        return value


def box_sums(integral: np.ndarray, h: int, w: int) -> np.ndarray:
    """Return the sums over every ``h`` x ``w`` window (valid placements) of an integral image
    (``cv2.integral`` output, one row and column larger than the image)."""
    out = integral[h:, w:] - integral[:-h, w:]
    out -= integral[h:, :-w]
    out += integral[:-h, :-w]
    return out


class SearchImage:
    """The search crop prepared once per frame; its spectra are reused for every template.

    Args:
        image: ``(H, W)`` gray search image (any real dtype; 0..255).
        valid: ``(H, W)`` bool, False where the image has no data (outside the map).
        method: one of :data:`METHODS`.
        backend: one of :data:`BACKENDS`.
        fft_workers: threads for ``scipy.fft`` (-1 = all cores).
    """

    def __init__(self, image: np.ndarray, valid: np.ndarray, method: str = 'ccoeff_normed',
                 backend: str = 'fft', fft_workers: int = 1) -> None:
        if method not in METHODS:
            raise ValueError(f'SearchImage.method: expected one of {list(METHODS)}, '
                             f'got {method!r}')
        if backend not in BACKENDS:
            raise ValueError(f'SearchImage.backend: expected one of {list(BACKENDS)}, '
                             f'got {backend!r}')
        self.method, self.backend, self.fft_workers = method, backend, fft_workers
        self.all_valid = bool(valid.all())
        self.empty = not valid.any()
        if self.empty:
            return
        h, w = image.shape
        # Valid-mode correlation never wraps when the FFT is at least the image size.
        self.fft_shape = (scipy.fft.next_fast_len(h), scipy.fft.next_fast_len(w, real=True))
        # The image lives in the top-left of a zero-padded FFT buffer (scipy's own padding is
        # slower than this copy).
        self._buf = np.zeros(self.fft_shape, np.float32)
        view = self._buf[:h, :w]
        view[...] = image
        if self.all_valid:
            mean = cv2.mean(view)[0]
        else:
            mean = cv2.mean(view, mask=valid.astype(np.uint8))[0]
            view[~valid] = mean
            # Integral image of the invalid pixels: placements touching them are excluded.
            self._invalid_sum = cv2.integral((~valid).astype(np.uint8))
        if method == 'ccoeff_normed':
            # Shift-invariant for the zero-mean NCC; smaller magnitudes keep float32 sums exact.
            view -= np.float32(mean)
        self.image = view
        self._spec: np.ndarray | None = None
        self._spec2: np.ndarray | None = None
        self._moments: dict[tuple, tuple[np.ndarray, np.ndarray, float]] = {}
        self._std: dict[tuple, np.ndarray] = {}

    def precompute(self, full_template_px: int | None) -> None:
        """Compute now what :meth:`surface` would compute lazily: the image spectrum and the
        window moments of an all-valid ``full_template_px`` square template (None: the
        spectrum of the squared image, which masked templates need, instead)."""
        if self.empty:
            return
        self._image_spectrum()
        h, w = self.image.shape
        size = full_template_px
        if size is not None and size <= min(h, w):
            self._window_std(np.ones((size, size), bool), (h - size + 1, w - size + 1), None)
        elif self._spec2 is None:
            self._spec2 = scipy.fft.rfft2(self._buf * self._buf, workers=self.fft_workers)

    def _image_spectrum(self) -> np.ndarray:
        if self._spec is None:
            self._spec = scipy.fft.rfft2(self._buf, workers=self.fft_workers)
        return self._spec

    def _rfft(self, a: np.ndarray) -> np.ndarray:
        """Return the spectrum of a small kernel at the FFT size.

        Rows first, then the zero-padded columns: skips the transforms of the all-zero rows.
        """
        rows = scipy.fft.rfft(a, n=self.fft_shape[1], axis=1, workers=self.fft_workers)
        return scipy.fft.fft(rows, n=self.fft_shape[0], axis=0, workers=self.fft_workers)

    def _corr(self, prod: np.ndarray, out: tuple[int, int]) -> np.ndarray:
        """Inverse of a (scratch) product spectrum, cropped to the valid placements."""
        full = scipy.fft.irfft2(prod, s=self.fft_shape, workers=self.fft_workers,
                                overwrite_x=True)
        return full[:out[0], :out[1]]

    def _window_moments(self, mask: np.ndarray, out: tuple[int, int],
                        mask_spectrum: MaskSpectrum | None
                        ) -> tuple[np.ndarray, np.ndarray, float]:
        """Mean of I and of I^2 under the mask at every placement, and the mask's pixel count.

        Both ``out``-shaped float32, cached per mask (the yaw candidates share one mask); the
        caller must not modify them.
        """
        h, w = mask.shape
        full = bool(mask.all())
        key = mask_key(mask)
        if key in self._moments:
            return self._moments[key]
        if full:
            # Box filters (OpenCV sums float input in double precision) instead of FFTs.
            kw: dict[str, Any] = {'ksize': (w, h), 'anchor': (0, 0), 'normalize': True,
                                  'borderType': cv2.BORDER_REPLICATE}
            moments = (cv2.boxFilter(self.image, -1, **kw)[:out[0], :out[1]],
                       cv2.sqrBoxFilter(self.image, -1, **kw)[:out[0], :out[1]], float(h * w))
        else:
            spec = self._image_spectrum()
            if self._spec2 is None:
                self._spec2 = scipy.fft.rfft2(self._buf * self._buf,
                                              workers=self.fft_workers)
            spectra = mask_spectrum or MaskSpectra(1, self.fft_workers)
            m_conj, count = spectra(mask, self.fft_shape)
            mean = self._corr(spec * m_conj, out)
            sqm = self._corr(self._spec2 * m_conj, out)
            mean *= np.float32(1.0 / count)
            sqm *= np.float32(1.0 / count)
            moments = (mean, sqm, count)
        self._moments[key] = moments
        return moments

    def _window_std(self, mask: np.ndarray, out: tuple[int, int],
                    mask_spectrum: MaskSpectrum | None
                    ) -> tuple[np.ndarray, float]:
        """Standard deviation (zero-mean NCC; else root mean square) of I under the mask at
        every placement, floored at 0.1 gray, and the mask's pixel count; cached per mask."""
        mean, sqm, count = self._window_moments(mask, out, mask_spectrum)
        key = mask_key(mask)
        if key not in self._std:
            if self.method == 'ccoeff_normed':
                var = np.multiply(mean, mean)
                np.subtract(sqm, var, out=var)
                np.maximum(var, np.float32(1e-2), out=var)
            else:
                var = np.maximum(sqm, np.float32(1e-2))
            self._std[key] = np.sqrt(var, out=var)
        return self._std[key], count

    def surface(self, tmpl: np.ndarray, mask: np.ndarray, mask_spectrum: MaskSpectrum | None
                ) -> np.ndarray:
        """NCC for every placement of ``tmpl`` (h, w) fully inside the search image.

        Returns ``(H - h + 1, W - w + 1)`` float32; ``-inf`` where the placement touches search
        pixels outside the map. Windows of (almost) constant image get a score near 0: their
        variance is floored at 0.01 gray^2, which bounds ``|NCC|`` by ``sqrt(var / 0.01)``.
        """
        h, w = tmpl.shape
        out = (self.image.shape[0] - h + 1, self.image.shape[1] - w + 1)
        zero_mean = self.method == 'ccoeff_normed'
        if self.backend == 'opencv':
            full = bool(mask.all())
            surf = cv2.matchTemplate(self.image, np.ascontiguousarray(tmpl, np.float32),
                                     _CV_METHOD[self.method],
                                     mask=None if full else mask.astype(np.float32))
            surf = np.nan_to_num(surf, nan=0.0, posinf=0.0, neginf=0.0)
        else:
            tv = tmpl[mask]
            t = np.where(mask, tmpl - np.float32(tv.mean()) if zero_mean else tmpl, 0.0)
            t = t.astype(np.float32)
            t_norm = float(np.sqrt(np.sum(t.astype(np.float64) ** 2)))
            prod = self._rfft(t)
            np.conj(prod, out=prod)
            np.multiply(prod, self._image_spectrum(), out=prod)
            num = self._corr(prod, out)
            std, count = self._window_std(mask, out, mask_spectrum)
            # NCC = num / (|t| * sqrt(count * var)).
            surf = cv2.divide(num, std,
                              scale=1.0 / (t_norm * math.sqrt(count) + 1e-30))
        np.clip(surf, -1.0, 1.0, out=surf)
        if not self.all_valid:
            surf[box_sums(self._invalid_sum, h, w) > 0] = -np.inf
        return surf


def mask_key(mask: np.ndarray) -> tuple:
    """Cache key of a template mask: its shape, plus its bits unless it is all True."""
    h, w = mask.shape
    return (h, w, None if mask.all() else np.packbits(mask).tobytes())


def masked_ncc(image: np.ndarray, template: np.ndarray, mask: np.ndarray | None = None,
               method: str = 'ccoeff_normed', backend: str = 'fft') -> np.ndarray:
    """Masked NCC of a template over an image, valid placements only.

    The same numbers as ``cv2.matchTemplate(image, template, TM_..._NORMED, mask=mask)`` for a
    binary mask (up to float32 rounding), with an FFT implementation that is several times faster
    for masked templates.

    Args:
        image: ``(H, W)`` gray image.
        template: ``(h, w)`` gray template, ``h <= H``, ``w <= W``.
        mask: ``(h, w)`` bool, True where the template counts; ``None`` = all.
        method: one of :data:`METHODS`.
        backend: one of :data:`BACKENDS`.

    Returns:
        ``(H - h + 1, W - w + 1)`` float32 surface; entry ``[y, x]`` places the template's top-left
        pixel on image pixel ``(x, y)``.
    """
    method = str(method).lower().removeprefix('tm_')
    mask = np.ones(template.shape, bool) if mask is None else np.asarray(mask, bool)
    img = np.asarray(image, np.float32)
    search = SearchImage(img, np.ones(img.shape, bool), method, backend)
    return search.surface(np.asarray(template, np.float32), mask, MaskSpectra(1))


__all__ = ['BACKENDS', 'box_sums', 'MaskSpectra', 'mask_key', 'masked_ncc', 'METHODS',
           'SearchImage']
