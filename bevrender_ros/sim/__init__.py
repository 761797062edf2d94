"""Synthetic off-road worlds: a georeferenced aerial map and a trinocular camera + VIO rosbag2.

Entry points: :func:`simulate` (also ``bevrender simulate``) and
:func:`~bevrender_ros.sim.preview.save_preview`. Modules, one job each: ``noise`` (procedural
noise), ``world`` (terrain, land cover, objects, the aerial map), ``trajectory``, ``vio`` (drift
model), ``appearance`` (map-to-ground gap), ``render`` (camera ray caster), ``presets``,
``bagwriter`` (all ROS messages), ``simulate`` (orchestration), ``preview``, ``cli``.
"""

from bevrender_ros.sim.simulate import SimError, simulate, SimSummary

__all__ = ['SimError', 'SimSummary', 'simulate']
