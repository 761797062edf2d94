"""Training from rosbag2 recordings + an aerial map: cache, samples, loop (DDP), validation.

Modules: :mod:`truth` (ground truth from PoseStamped / Odometry / NavSatFix), :mod:`cache`
(network-resolution images, labels, poses per sequence), :mod:`dataset` (windows, split),
:mod:`data` (config -> datasets, simulated worlds), :mod:`train` (the loop and the torchrun
entry point) over :mod:`run_setup` (ranks, data, model, optimiser, resume), :mod:`model_setup`
(the network and its starting weights), :mod:`optimizer` (AdamW, LR schedule), :mod:`step`
(one optimisation step), :mod:`augment` (photometric jitter + normalisation),
:mod:`checkpoints` (layout, load, save), :mod:`run_log` (metrics, log lines), :mod:`validate`
(NCC validation); :mod:`args` (the train arguments), :mod:`cli` (``bevrender train`` /
``export`` / ``card``), :mod:`card` (model card).
"""
