"""Training samples from cached recordings: windows of 5 history frames + the current frame.

A sample (the paper's, Sec. III-D) is the current frame ``i`` and ``history`` frames drawn from
the ``window_s`` seconds before it, oldest first, with the relative SE(2) motions between them
and the label of the current frame::

    images   (T, V, 3, H, W) uint8 RGB           T = history + 1, network input size
    motions  (T, 3) float32                      motions[t] = pose[t-1].between(pose[t])
                                                 (dx m, dy m, dyaw rad); motions[0] = 0
    label    (3, S, S) float32 in [0, 1]         crop_heading_up(map, truth_i, S, res)
    valid    (S, S) bool                         label pixel inside the map
    labels   (T, 3, S, S), valids (T, S, S)      every frame's label (``supervise='all'``)

History sampling (``history_mode``):

* ``'random'``: ``history`` distinct frames uniformly from the window, in time order (paper).
* ``'recent'``: the ``history`` frames just before ``i`` (the node's cadence: one recurrent
  step per frame; see :mod:`bevrender_ros.model.renderer`).
* ``'mixed'`` (default): ``'recent'`` with probability ``recent_prob``, else ``'random'``, so
  the network is trained for both the paper's window and the node's recurrent use.

Motions come from the ground truth (``motion_source='truth'``, as the paper trains) or from
VIO (``'odom'``, as the node runs). Randomness is a pure function of ``(seed, epoch, index)``,
so samples do not depend on the number of data-loader workers or DDP ranks.

Split (:func:`split_frames`): whole sequences (``val_sequences``) and/or contiguous time blocks
(every ``val_every``-th block of ``block_s`` seconds); frames closer than ``guard_s`` to a frame
of the other split are dropped, and history is drawn only from the sample's own block, so no
training frame neighbours a validation frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from bevrender_ros.geometry import SE2
from bevrender_ros.training.cache import SequenceCache

HISTORY_MODES = ('random', 'recent', 'mixed')
TRAIN, VAL, GUARD = 0, 1, 2


@dataclass(frozen=True)
class SampleConfig:
    """How samples are drawn.

    Attributes:
        history: history frames per sample (5 in the paper).
        window_s: the history lies within this many seconds before the current frame.
        history_mode: see the module docstring.
        recent_prob: probability of ``'recent'`` in ``'mixed'`` mode.
        motion_source: ``'truth'`` or ``'odom'``.
        supervise: ``'last'`` (the paper: only the current frame's render is supervised) or
            ``'all'`` (the render after every recurrent step is: T supervised renders for the
            cost of T encoder passes; the samples also carry every frame's label).
    """

    history: int = 5
    window_s: float = 5.0
    history_mode: str = 'mixed'
    recent_prob: float = 0.5
    motion_source: str = 'truth'
    supervise: str = 'last'

    def __post_init__(self) -> None:
        if self.history_mode not in HISTORY_MODES:
            raise ValueError(f'history_mode must be one of {HISTORY_MODES}, '
                             f'got {self.history_mode!r}')
        if self.motion_source not in ('truth', 'odom'):
            raise ValueError("motion_source must be 'truth' or 'odom', "
                             f'got {self.motion_source!r}')
        if self.supervise not in ('last', 'all'):
            raise ValueError(f"supervise must be 'last' or 'all', got {self.supervise!r}")
        if self.history < 0 or not self.window_s > 0:
            raise ValueError('history must be >= 0 and window_s > 0')


def split_frames(cache: SequenceCache, *, val_sequence: bool = False, block_s: float = 0.0,
                 val_every: int = 0, guard_s: float = 6.0) -> tuple[np.ndarray, np.ndarray]:
    """Assign each frame of a sequence to train, val or guard.

    Args:
        cache: the sequence.
        val_sequence: the whole sequence is validation.
        block_s: length of the contiguous time blocks (s); 0 = no block split.
        val_every: every ``val_every``-th block (the last of each group) is validation.
        guard_s: frames within this time of a frame of the other split become guard frames
            (used by neither); must be at least the sample window.

    Returns:
        ``role`` ``(F,)`` int8 (TRAIN, VAL, GUARD) and ``segment`` ``(F,)`` int32: the id of the
        contiguous same-role run a frame lies in (history never crosses a segment).
    """
    stamps = np.asarray(cache.stamps, dtype=np.int64)
    n = len(stamps)
    role = np.full(n, VAL if val_sequence else TRAIN, dtype=np.int8)
    if not val_sequence and block_s > 0 and val_every > 0:
        t = (stamps - stamps[0]) * 1e-9
        block = np.floor(t / block_s).astype(int)
        role[(block % val_every) == val_every - 1] = VAL
        is_val = role == VAL
        t_val, t_train = t[is_val], t[~is_val]
        guard = np.zeros(n, bool)
        if len(t_val) and len(t_train):
            # Distance of every frame to the nearest frame of the other split.
            for i in range(n):
                other = t_train if is_val[i] else t_val
                j = np.searchsorted(other, t[i])
                near = [abs(other[k] - t[i]) for k in (j - 1, j) if 0 <= k < len(other)]
                guard[i] = min(near) < guard_s
        # Guard the training side only: validation blocks stay whole.
        role[guard & ~is_val] = GUARD
    segment = np.concatenate([[0], np.cumsum(role[1:] != role[:-1])]).astype(np.int32)
    return role, segment


class WindowDataset(Dataset):
    """Samples of one split over several cached sequences (see the module docstring).

    Args:
        caches: the sequences.
        roles, segments: per sequence, from :func:`split_frames`.
        want: which role this dataset serves (TRAIN or VAL).
        sample: sampling settings.
        seed: base seed; call :meth:`set_epoch` to redraw the history per epoch.
        fixed: validation: draws depend on ``(seed, index)`` only, never on the epoch.
    """

    def __init__(self, caches: Sequence[SequenceCache], roles: Sequence[np.ndarray],
                 segments: Sequence[np.ndarray], want: int, sample: SampleConfig,
                 seed: int = 0, fixed: bool = False) -> None:
        self.caches = list(caches)
        self.roles = list(roles)
        self.segments = list(segments)
        self.sample = sample
        self.seed = int(seed)
        self.fixed = fixed
        self.epoch = 0
        window_ns = int(sample.window_s * 1e9)
        index: list[tuple[int, int, int]] = []    # (sequence, frame, first candidate)
        for s, (cache, role, seg) in enumerate(zip(self.caches, self.roles, self.segments)):
            stamps = np.asarray(cache.stamps, dtype=np.int64)
            for i in range(len(stamps)):
                if role[i] != want:
                    continue
                first = int(np.searchsorted(stamps, stamps[i] - window_ns, side='left'))
                while first < i and seg[first] != seg[i]:
                    first += 1
                if i - first >= sample.history:
                    index.append((s, i, first))
        self.index = index

    def __len__(self) -> int:
        return len(self.index)

    def set_epoch(self, epoch: int) -> None:
        """Redraw the histories (training); no effect with ``fixed``."""
        self.epoch = int(epoch)

    def frame_indices(self, k: int) -> tuple[int, list[int]]:
        """``(sequence, frame indices oldest first, current last)`` of sample ``k``."""
        s, i, first = self.index[k]
        epoch = 0 if self.fixed else self.epoch
        rng = np.random.default_rng((self.seed, epoch, k))
        cands = np.arange(first, i)
        h = self.sample.history
        mode = self.sample.history_mode
        if mode == 'mixed':
            mode = 'recent' if rng.random() < self.sample.recent_prob else 'random'
        if h == 0:
            chosen: list[int] = []
        elif mode == 'recent':
            chosen = [int(j) for j in cands[-h:]]
        else:
            chosen = sorted(int(j) for j in rng.choice(cands, size=h, replace=False))
        return s, chosen + [i]

    def __getitem__(self, k: int) -> dict[str, torch.Tensor]:
        s, frames = self.frame_indices(k)
        cache = self.caches[s]
        poses_arr = cache.truth if self.sample.motion_source == 'truth' else cache.odom
        poses = [SE2(*map(float, poses_arr[j])) for j in frames]
        motions = [(0.0, 0.0, 0.0)] + [poses[t - 1].between(poses[t]).as_tuple()
                                       for t in range(1, len(poses))]
        images = np.stack([cache.images[j] for j in frames])          # (T, V, H, W, 3)
        label = np.array(cache.labels[frames[-1]])
        item = {
            'images': torch.from_numpy(images).permute(0, 1, 4, 2, 3).contiguous(),
            'motions': torch.tensor(motions, dtype=torch.float32),
            'label': torch.from_numpy(label).permute(2, 0, 1).float().div_(255.0),
            'valid': torch.from_numpy(np.asarray(cache.label_valid[frames[-1]]).copy()),
        }
        if self.sample.supervise == 'all':
            labels = np.stack([cache.labels[j] for j in frames])      # (T, S, S, 3)
            item['labels'] = torch.from_numpy(labels).permute(0, 3, 1, 2).float().div_(255.0)
            item['valids'] = torch.from_numpy(
                np.stack([cache.label_valid[j] for j in frames]))
        return item

    def summary(self) -> dict[str, object]:
        """Plain-data description (for logs and the model card)."""
        per_seq: dict[str, int] = {}
        for s, _i, _f in self.index:
            per_seq[self.caches[s].name] = per_seq.get(self.caches[s].name, 0) + 1
        return {'samples': len(self), 'per_sequence': per_seq}
