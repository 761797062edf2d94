"""Plausibility checks of every input message, and the catch-all of the node's entry points.

ROS-free and duck-typed (rclpy messages and rosbags dataclasses alike). Each check either returns
the value the core may use or raises :class:`InputRejected`, which names the message field and
the :class:`~bevrender_ros.pipeline.Counters` field the node bumps for it. Finiteness is not
enough: a position of 1e300 m is finite and turns a covariance into ``inf`` two steps later, so
positions are bounded, VIO steps are bounded by a speed, covariances must be positive
semi-definite and bounded, quaternions unit length within a tolerance, and camera images of the
calibrated size.

:class:`EntryGuard` wraps the node's callbacks, timer and worker loop: nothing raised there ends
the process; it is logged (throttled per entry point and problem, naming the topic and field)
and counted.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass
import math
import time
import traceback
from typing import Any, Callable, Iterator

import numpy as np

from bevrender_ros.geometry import PinholeCamera, SE2
from bevrender_ros.images import check_image_layout, ImageDecodeError
from bevrender_ros.messages import MessageError, pose_to_se2

#: Variances above this (m^2 or rad^2: a standard deviation of 1000 km) are not a measurement.
MAX_VARIANCE = 1e12
#: A VIO step may exceed ``max_speed * dt`` by this much (m): stamp jitter and VIO noise.
SPEED_SLACK_M = 0.5
#: This many consecutive VIO poses that are too fast for the last accepted one but consistent
#: with each other mean the VIO itself jumped (re-initialised): they become the new track.
VIO_JUMP_CONFIRMATIONS = 5
#: Seconds between two log lines of one entry point and one kind of problem.
LOG_THROTTLE_S = 5.0


class InputRejected(MessageError):
    """A message the node must not use, with the counter it is counted in.

    Attributes:
        counter: name of the :class:`~bevrender_ros.pipeline.Counters` field to bump.
        field: the offending message field (``pose.pose.position``, ``height``, ...).
    """

    def __init__(self, counter: str, field: str, detail: str) -> None:
        super().__init__(detail)
        self.counter = counter
        self.field = field


@dataclass(frozen=True)
class InputLimits:
    """The plausibility limits (node parameters ``max_position_m``, ``max_vio_speed_mps``,
    ``quaternion_norm_tolerance``)."""

    max_position_m: float = 1e5
    max_speed_mps: float = 40.0
    quaternion_tolerance: float = 0.1

    def __post_init__(self) -> None:
        for name in ('max_position_m', 'max_speed_mps', 'quaternion_tolerance'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f'InputLimits.{name}: expected a positive number, got {value!r}')


def checked_pose(pose: Any, what: str, limits: InputLimits, counter: str,
                 bound_counter: str | None = None) -> SE2:
    """``geometry_msgs/Pose`` -> ``SE2``: finite, unit quaternion within the tolerance, and
    ``|x|, |y|, |z| <= limits.max_position_m``.

    Raises :class:`InputRejected` with ``counter`` (``bound_counter`` for the position bound).
    """
    try:
        se2 = pose_to_se2(pose, what, limits.quaternion_tolerance)
    except MessageError as exc:
        field = 'orientation' if 'quaternion' in str(exc) else 'position/orientation'
        raise InputRejected(counter, field, str(exc)) from None
    p = pose.position
    biggest = max(abs(float(p.x)), abs(float(p.y)), abs(float(p.z)))
    if biggest > limits.max_position_m:
        raise InputRejected(bound_counter or counter, 'position',
                            f'{what}: position ({float(p.x):.6g}, {float(p.y):.6g}, '
                            f'{float(p.z):.6g}) is beyond max_position_m = '
                            f'{limits.max_position_m:g} m')
    return se2


def checked_covariance6(values: Any, what: str, counter: str) -> np.ndarray:
    """A ROS 6x6 row-major covariance (36 numbers) -> ``(6, 6)`` array, or InputRejected.

    Accepted: finite, symmetric (to 1e-6 relative), diagonal >= 0 and <= :data:`MAX_VARIANCE`,
    positive semi-definite (smallest eigenvalue >= -1e-9 of the largest). All zeros (a driver
    that does not fill it) is accepted.
    """
    try:
        cov = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise InputRejected(counter, 'covariance', f'{what}: covariance is not numeric') from None
    if cov.size != 36:
        raise InputRejected(counter, 'covariance',
                            f'{what}: covariance has {cov.size} values, expected 36')
    cov = cov.reshape(6, 6)
    if not np.all(np.isfinite(cov)):
        raise InputRejected(counter, 'covariance', f'{what}: covariance has non-finite values')
    diag = np.diag(cov)
    if np.any(diag < 0) or np.any(diag > MAX_VARIANCE):
        raise InputRejected(counter, 'covariance',
                            f'{what}: covariance diagonal {diag.tolist()} outside [0, '
                            f'{MAX_VARIANCE:g}]')
    scale = float(np.max(np.abs(cov)))
    if scale == 0.0:
        return cov
    if not np.allclose(cov, cov.T, rtol=1e-6, atol=1e-9 * scale):
        raise InputRejected(counter, 'covariance', f'{what}: covariance is not symmetric')
    smallest = float(np.linalg.eigvalsh(0.5 * (cov + cov.T))[0])
    if smallest < -1e-9 * scale:
        raise InputRejected(counter, 'covariance',
                            f'{what}: covariance is not positive semi-definite (eigenvalue '
                            f'{smallest:.3g})')
    return cov


def checked_stamp(stamp: Any, what: str, counter: str) -> int:
    """``builtin_interfaces/Time`` -> ns; ``nanosec`` must be below 1e9."""
    sec, nanosec = int(stamp.sec), int(stamp.nanosec)
    if not 0 <= nanosec < 1_000_000_000:
        raise InputRejected(counter, 'header.stamp.nanosec',
                            f'{what}: header.stamp.nanosec = {nanosec} is not below 1e9')
    return sec * 1_000_000_000 + nanosec


def check_image_header(msg: Any, camera: PinholeCamera, what: str) -> None:
    """A ``sensor_msgs/Image`` must have the calibrated size and a layout its data can hold
    (encoding, ``step``, data length); counted in ``images_rejected``. Checked on arrival, so a
    bad image never takes the synchronisation slot of the good one of the same instant.

    ``CompressedImage`` carries no size outside its data: it is checked when decoded (the
    decoder names the problem, ``dropped_decode``; the renderer a wrong size, ``dropped_error``).
    """
    if hasattr(msg, 'format'):
        return
    height, width = int(msg.height), int(msg.width)
    if (height, width) != (camera.height, camera.width):
        raise InputRejected('images_rejected', 'height/width',
                            f'{what}: image is {width}x{height} px, camera {camera.name} is '
                            f'calibrated for {camera.width}x{camera.height}')
    try:
        check_image_layout(msg)
    except ImageDecodeError as exc:
        raise InputRejected('images_rejected', 'encoding/step/data', f'{what}: {exc}') from None


class SpeedGate:
    """Refuses VIO poses that imply an impossible speed since the last accepted one.

    A pose more than ``max_speed * dt + SPEED_SLACK_M`` from the last accepted pose is refused
    (``odometry_too_fast``), unless :data:`VIO_JUMP_CONFIRMATIONS` refused poses in a row agree
    with each other: then the VIO itself jumped, the gate takes the newest as its new reference
    and :meth:`check` returns True ("the track jumped") so the caller can re-anchor.
    """

    def __init__(self, max_speed_mps: float) -> None:
        self.max_speed_mps = max_speed_mps
        self._last: tuple[int, SE2] | None = None
        self._refused: list[tuple[int, SE2]] = []

    def reset(self) -> None:
        """Forget the reference (time jump)."""
        self._last = None
        self._refused.clear()

    def _plausible(self, a: tuple[int, SE2], b: tuple[int, SE2]) -> bool:
        dt = abs(b[0] - a[0]) * 1e-9
        return a[1].distance_to(b[1]) <= self.max_speed_mps * dt + SPEED_SLACK_M

    def check(self, stamp_ns: int, pose: SE2, what: str) -> bool:
        """Accept ``pose`` (returns whether the VIO track jumped) or raise InputRejected."""
        sample = (stamp_ns, pose)
        if self._last is None or stamp_ns <= self._last[0] or self._plausible(self._last, sample):
            if self._last is None or stamp_ns > self._last[0]:
                self._last = sample
            self._refused.clear()
            return False
        if self._refused and not self._plausible(self._refused[-1], sample):
            self._refused.clear()
        self._refused.append(sample)
        if len(self._refused) >= VIO_JUMP_CONFIRMATIONS:
            self._last = sample
            self._refused.clear()
            return True
        dt = (stamp_ns - self._last[0]) * 1e-9
        raise InputRejected('odometry_too_fast', 'pose.pose.position',
                            f'{what}: {pose.distance_to(self._last[1]):.1f} m in {dt:.3f} s '
                            f'is faster than max_vio_speed_mps = {self.max_speed_mps:g}')


class Throttle:
    """At most one log line per key and ``period_s``; counts what it held back."""

    def __init__(self, period_s: float = LOG_THROTTLE_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.period_s = period_s
        self._clock = clock
        self._last: dict[str, float] = {}
        self.suppressed: dict[str, int] = {}

    def ready(self, key: str) -> bool:
        """Whether a line for ``key`` may be logged now (and note it)."""
        now = self._clock()
        if now - self._last.get(key, -math.inf) < self.period_s:
            self.suppressed[key] = self.suppressed.get(key, 0) + 1
            return False
        self._last[key] = now
        return True


def where(exc: BaseException) -> str:
    """``file.py:line in function`` of the innermost frame of an exception (no traceback)."""
    frames = traceback.extract_tb(exc.__traceback__)
    if not frames:
        return 'unknown location'
    last = frames[-1]
    return f'{last.filename.rsplit("/", 1)[-1]}:{last.lineno} in {last.name}'


class EntryGuard:
    """The catch-all of the node's entry points (callbacks, timer, worker).

    ``with guard.entry('vio/odom'):`` runs the body; :class:`InputRejected` bumps its counter
    and logs a warning (``error`` for ``initialpose``); any other exception bumps
    ``callback_errors`` (and ``callback_error_sources[entry]``) and logs an error with the
    exception type and where it was raised. Nothing propagates. Log lines are throttled per
    entry point and kind of problem.

    Args:
        counters: the node's counters (any object with the named int attributes and a
            ``callback_error_sources`` dict).
        warn, error: loggers taking one line.
    """

    def __init__(self, counters: Any, warn: Callable[[str], None],
                 error: Callable[[str], None], throttle: Throttle | None = None) -> None:
        self.counters = counters
        self.warn, self.error = warn, error
        self.throttle = throttle or Throttle()

    def bump(self, counter: str) -> None:
        """Add one to a counter field."""
        setattr(self.counters, counter, getattr(self.counters, counter) + 1)

    def reject(self, entry: str, exc: InputRejected) -> None:
        """Count and log a refused message."""
        self.bump(exc.counter)
        if self.throttle.ready(f'{entry}:{exc.counter}:{exc.field}'):
            self._log(entry == 'initialpose',
                      f'dropping {entry} message ({exc.field}): {exc} [{exc.counter}]')

    def _log(self, error: bool, line: str) -> None:
        # One call site per severity (rclpy's logger refuses a severity change at one site),
        # and a logger that fails must not take the guard down with it.
        try:
            if error:
                self.error(line)
            else:
                self.warn(line)
        except Exception:  # noqa: BLE001
            pass

    def unexpected(self, entry: str, exc: BaseException) -> None:
        """Count and log an exception nobody expected."""
        self.counters.callback_errors += 1
        sources = self.counters.callback_error_sources
        sources[entry] = sources.get(entry, 0) + 1
        if self.throttle.ready(f'{entry}:{type(exc).__name__}'):
            self._log(True, f'{entry}: {type(exc).__name__}: {exc} (at {where(exc)}); dropped '
                            'the message, still running [callback_errors]')

    @contextmanager
    def entry(self, name: str) -> Iterator[None]:
        """Run a block as the entry point ``name``: never raises (except BaseExceptions such
        as KeyboardInterrupt and SystemExit)."""
        try:
            yield
        except InputRejected as exc:
            try:
                self.reject(name, exc)
            except Exception as inner:  # noqa: BLE001 - e.g. a counter that does not exist
                self.unexpected(name, inner)
        except Exception as exc:  # noqa: BLE001 - the point: nothing ends the process
            self.unexpected(name, exc)


def checked_initialpose(msg: Any, map_frame: str, contains: Callable[[np.ndarray], Any],
                        limits: InputLimits, default_sigmas: np.ndarray
                        ) -> tuple[SE2, np.ndarray, int]:
    """``PoseWithCovarianceStamped`` on ``initialpose`` -> (pose, (3, 3) covariance, stamp ns).

    Refused (``initialpose_rejected``, naming the field): a frame other than ``map_frame`` (an
    empty frame id is taken as ``map_frame``), a bad stamp, NaN/Inf, a quaternion off unit
    length (a zero one included), a position beyond ``max_position_m`` or outside the map, a
    covariance that is not finite, symmetric, positive semi-definite and bounded. A covariance
    with a zero x, y or yaw variance (not filled in) gets ``default_sigmas`` (x, y m; yaw rad).
    """
    what, counter = 'initialpose', 'initialpose_rejected'
    frame = str(msg.header.frame_id)
    if frame not in ('', map_frame):
        raise InputRejected(counter, 'header.frame_id',
                            f'{what}: frame {frame!r}, expected {map_frame!r}')
    stamp = checked_stamp(msg.header.stamp, what, counter)
    pose = checked_pose(msg.pose.pose, what, limits, counter)
    cov6 = checked_covariance6(msg.pose.covariance, what, counter)
    if not bool(contains(np.array([pose.x, pose.y]))):
        raise InputRejected(counter, 'pose.pose.position',
                            f'{what}: ({pose.x:.1f}, {pose.y:.1f}) is outside the map')
    cov = cov6[np.ix_([0, 1, 5], [0, 1, 5])]
    if np.any(np.diag(cov) <= 0):
        cov = np.diag(np.asarray(default_sigmas, float) ** 2)
    return pose, cov, stamp


def finite_pose(pose: SE2) -> bool:
    """Whether x, y and yaw of a pose are all finite (outputs are published only then)."""
    return all(math.isfinite(v) for v in pose.as_tuple())
