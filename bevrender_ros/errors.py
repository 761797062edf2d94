"""The package's one error tree: every error a user can cause derives from :class:`BevrenderError`.

A command-line tool (``bevrender ...``, ``localizer``) catches :class:`BevrenderError` alone and
exits 2 with the one-line message; anything else is a bug and keeps its traceback. Every class
also derives from the built-in exception it replaced (``ValueError`` or ``RuntimeError``), so
code that catches those keeps working.

::

    BevrenderError
    ├── ConfigError        a parameter, config file, override or flag has a wrong type or value
    ├── MapError           a map file is missing / corrupt, or a request falls outside the map
    ├── CalibrationError   a camera calibration file is missing or malformed
    ├── RecordingError     a recording is missing, unreadable or lacks a topic
    ├── MessageError       a message carries values the localizer must not use
    ├── ImageDecodeError   an image message cannot be decoded
    ├── ModelLoadError     an exported model is missing, unreadable or does not fit the rig
    ├── NotInitialized     the localizer has no initial pose yet
    ├── SimError           ``bevrender simulate``: bad output folder, map image or parameters
    ├── WorldError         a world folder's world.yaml is unreadable or not ``complete``
    └── TrajectoryError    no simulated trajectory fits the map

The classes are defined here and re-exported by the modules that raise them
(``bevrender_ros.maps.MapError`` is this ``MapError``), so both imports name the same class.
"""

from __future__ import annotations


class BevrenderError(Exception):
    """Base of every error the package raises on bad input; its message is one line that names
    the file, field or parameter at fault."""


class ConfigError(BevrenderError, ValueError):
    """A configuration value (node parameter, training config file or ``--set`` override,
    command-line flag) has a wrong type or value; the message names the key."""


class MapError(BevrenderError, ValueError):
    """A map file is missing, corrupt, unsupported, or a request falls outside the map."""


class CalibrationError(BevrenderError, ValueError):
    """A calibration file is missing or malformed."""


class RecordingError(BevrenderError, ValueError):
    """A recording is missing, unreadable or lacks a needed topic."""


class MessageError(BevrenderError, ValueError):
    """A message carries values the localizer must not use (NaN, non-rotation, ...)."""


class ImageDecodeError(BevrenderError, ValueError):
    """An image message cannot be decoded; the message says which field is wrong."""


class ModelLoadError(BevrenderError, RuntimeError):
    """An exported model is missing, unreadable or does not fit the expected rig / geometry."""


class NotInitialized(BevrenderError, RuntimeError):
    """No initial pose yet: the localizer does not know where on the map to search."""


class SimError(BevrenderError, ValueError):
    """A simulation user error: bad output directory, unusable map image, impossible
    parameters."""


class WorldError(BevrenderError, ValueError):
    """A world folder (:mod:`bevrender_ros.world_folder`) cannot be used: its world.yaml is
    unreadable, or says the simulation has not finished."""


class TrajectoryError(BevrenderError, RuntimeError):
    """No trajectory fits the map with the requested margin."""


class MapReadError(BevrenderError, ValueError):
    """Pixels of a map file cannot be read (a damaged tile): not a MapError, whose meaning to
    the matcher is "outside the map"; the node counts it as a dropped frame and logs it."""


class ResourceError(BevrenderError, ValueError):
    """A ``package://`` path names a package that cannot be found, or is malformed."""


class CalibrateError(BevrenderError, ValueError):
    """The recording lacks what the rig file needs (camera_info, a transform, ...)."""


class CorpusError(BevrenderError, ValueError):
    """The orthophoto corpus: a bad SOURCES file, a failed download, a checksum mismatch or an
    unknown image."""
