"""Synthetic off-road worlds: a georeferenced aerial map and a trinocular camera + VIO rosbag2.

Entry points: :func:`simulate` (also ``bevrender simulate``) and
:func:`~bevrender_ros.sim.preview.save_preview`. Modules, one job each: ``noise`` (procedural
noise), ``world`` (terrain and land cover), ``objects`` (trees, bushes, rocks and their
placement), ``aerial`` (the aerial map: sun, shading, shadows, object tops), ``image_world``
(a world on a user orthophoto, its trees found by :mod:`bevrender_ros.canopy`), ``trajectory``,
``vio`` (drift model), ``appearance`` (map-to-ground gap), ``render`` (camera ray caster),
``presets``, ``styles`` (map styles of ``offroad-varied``), ``bagwriter`` (all ROS messages),
``simulate`` (orchestration), ``preview``, ``orthophotos`` (the real-orthophoto corpus), ``cli``.
"""

from bevrender_ros.sim.simulate import SimError, simulate
from bevrender_ros.sim.summary import SimSummary

__all__ = ['SimError', 'SimSummary', 'simulate']
