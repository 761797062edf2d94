"""Training from rosbag2 recordings + an aerial map: cache, samples, loop (DDP), validation.

Modules: :mod:`truth` (ground truth from PoseStamped / Odometry / NavSatFix), :mod:`cache`
(network-resolution images, labels, poses per sequence), :mod:`dataset` (windows, split),
:mod:`data` (config -> datasets, simulated worlds), :mod:`train` (the loop), :mod:`validate`
(NCC validation), :mod:`cli` (``bevrender train`` / ``export``), :mod:`card` (model card).
"""
