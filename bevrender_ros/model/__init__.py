"""The BEVRender network (modules, recurrent step, render) and its TorchScript export.

Public API: :class:`BevRenderNet`, :class:`BevRenderConfig`, :func:`prepare_images` and the
normalisation constants, :func:`count_parameters`, :func:`export_torchscript`,
:func:`load_exported`, :class:`ModelLoadError` and :func:`window_motions` (relative SE(2)
motions of a window of poses).
"""

from bevrender_ros.model.config import BevRenderConfig
from bevrender_ros.model.export import export_torchscript, load_exported, ModelLoadError
from bevrender_ros.model.network import BevRenderNet
from bevrender_ros.model.params import count_parameters, format_parameter_table
from bevrender_ros.model.preprocess import (IMAGENET_MEAN, IMAGENET_STD, normalize_tensor,
                                            prepare_images)
from bevrender_ros.model.warp import window_motions

__all__ = [
    'BevRenderConfig', 'BevRenderNet', 'IMAGENET_MEAN', 'IMAGENET_STD', 'ModelLoadError',
    'count_parameters', 'export_torchscript', 'format_parameter_table', 'load_exported',
    'normalize_tensor', 'prepare_images', 'window_motions',
]
