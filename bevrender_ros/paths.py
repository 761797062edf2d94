"""Where the files named in parameters and options are: one resolver for node, evaluate, demo.

A path may be written three ways (``map_path``, ``cameras_file``, ``model_path``, ``--model``,
``--map``, ``--cameras``):

* absolute (``~`` is expanded): used as it is;
* ``package://PACKAGE/REL``: ``REL`` in the share directory of ``PACKAGE``, as the ament index
  finds it (``ros2 pkg prefix``; the file layout ``colcon build`` installs), so that
  ``package://bevrender_ros/models/bevrender_offroad.pt`` is the shipped model wherever the
  package is installed;
* relative: from the working directory when the file is there, else from this package's share
  directory (``models/bevrender_offroad.pt`` works from any directory once installed); when it
  is in neither, the working-directory path is returned and the loader names it.

Without an ament index entry (a source checkout, a virtual environment without colcon), this
package's share directory is the source checkout it is imported from, else the environment's
``share/bevrender_ros``.
"""

from __future__ import annotations

from pathlib import Path
import sys

from bevrender_ros.errors import ResourceError

PACKAGE = 'bevrender_ros'
PACKAGE_SCHEME = 'package://'


def _is_package_root(folder: Path, package: str) -> bool:
    """Whether ``folder`` holds the ``package.xml`` of ``package`` (source tree or share dir)."""
    manifest = folder / 'package.xml'
    try:
        return manifest.is_file() and f'<name>{package}</name>' in manifest.read_text()
    except OSError:
        return False


def fallback_share_dirs() -> list[Path]:
    """Where this package's share files are without the ament index, in the order tried: the
    source checkout this module is imported from, then ``<sys.prefix>/share/bevrender_ros``."""
    return [Path(__file__).resolve().parents[1], Path(sys.prefix) / 'share' / PACKAGE]


def package_share(package: str = PACKAGE, use_ament: bool = True) -> Path:
    """The share directory of ``package``: ament index first, then (this package only) the
    fallbacks of :func:`fallback_share_dirs`. Raises :class:`ResourceError` if none has it."""
    if use_ament:
        try:
            from ament_index_python.packages import (get_package_share_directory,
                                                     PackageNotFoundError)
        except ImportError:
            pass
        else:
            try:
                return Path(get_package_share_directory(package))
            except (PackageNotFoundError, ValueError, LookupError, OSError):
                pass  # OSError: no ament environment at all (AMENT_PREFIX_PATH unset)
    if package == PACKAGE:
        for folder in fallback_share_dirs():
            if _is_package_root(folder, package):
                return folder
    raise ResourceError(f'package {package!r} not found: it is not in the ament index '
                        '(AMENT_PREFIX_PATH; source the install space: source '
                        'install/setup.bash)')


def resolve_resource(value: str | Path, base: Path | None = None, use_ament: bool = True
                     ) -> Path:
    """The file a parameter or option names (see the module docstring for the three forms).

    Args:
        value: the path as written; must not be empty.
        base: folder that relative paths are taken from first (default: the working directory).
        use_ament: look packages up in the ament index (tests turn it off for the fallback).
    """
    text = str(value)
    if not text:
        raise ResourceError('empty path')
    if text.startswith(PACKAGE_SCHEME):
        package, _, rel = text[len(PACKAGE_SCHEME):].partition('/')
        if not package or not rel.strip('/'):
            raise ResourceError(f'{text}: expected package://PACKAGE/PATH')
        return package_share(package, use_ament) / rel
    path = Path(text).expanduser()
    if path.is_absolute():
        return path
    local = path if base is None else base / path
    if local.exists():
        return local
    try:
        shared = package_share(PACKAGE, use_ament) / path
    except ResourceError:
        return local
    return shared if shared.exists() else local


def resource_arg(text: str) -> Path:
    """argparse ``type=`` for a path option: :func:`resolve_resource`, errors as usage errors."""
    import argparse
    try:
        return resolve_resource(text)
    except ResourceError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
