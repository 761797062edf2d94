"""How torch's OpenMP threads wait between parallel regions: the one setting for every process.

Must run before ``torch`` is imported (libgomp reads its environment once, at load).

torch's CPU wheels use GNU OpenMP, whose idle threads spin 300,000 times before they sleep.
Beside the node's executor, DDS and the matcher on 2 cores that spinning starved the other
threads and made the network path ~6x slower (bench: 948 -> 57 ms per frame with
``OMP_WAIT_POLICY=PASSIVE``). A short spin (``GOMP_SPINCOUNT=10000``) is as fast as the
default when the network runs alone (30.8 ms step + render vs 36.5 ms passive), but with the
map search running beside it the network step took 104 ms (``bevrender bench``, 2026-12-14), so
threads wait passively. The network itself now runs on one thread
(:class:`~bevrender_ros.model.renderer.ModelRenderer`), which needs no waiting at all; the
policy still matters for the training and evaluation commands. A user's own
``OMP_WAIT_POLICY`` wins.
"""

from __future__ import annotations

import os


def configure_openmp_waiting() -> None:
    """Make idle OpenMP threads sleep at once unless the environment already says otherwise."""
    os.environ.setdefault('OMP_WAIT_POLICY', 'PASSIVE')
