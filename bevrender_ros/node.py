"""The ``localizer`` ROS 2 node: a thin rclpy layer over :mod:`bevrender_ros.localizer`.

Threads: the executor thread only files incoming messages (camera sync, VIO buffer) and never
decodes or renders; one worker thread localizes the newest complete frame. When frames arrive
faster than they are processed, the waiting frame is replaced by the newer one and counted as
dropped, so no queue grows. Everything that does not need rclpy lives in
:mod:`bevrender_ros.pipeline`.
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from typing import Any

import numpy as np

from bevrender_ros.errors import BevrenderError
from bevrender_ros.frames import Frame, FrameAssembler
from bevrender_ros.geometry import SE2
from bevrender_ros.images import ImageDecodeError, image_fields
from bevrender_ros.localizer import FrameResult, NotInitialized
from bevrender_ros.maps import MapError
from bevrender_ros.messages import MessageError, pose_to_se2
from bevrender_ros.runtime import configure_process
from bevrender_ros.params import (apply_changes, ConfigError, NodeSettings, PARAMS, ParamSpec,
                                  settings_from_values, SPECS)
from bevrender_ros.pipeline import (BACKWARD_JUMP_NS, build_localizer, Counters, covariance6,
                                    FrameMailbox, pose_msg_fields, STALE_WINDOW_S)
from bevrender_ros.sync import stamp_to_ns

HELP_EPILOG = ('Run: ros2 run bevrender_ros localizer --ros-args --params-file '
               'config/localizer.yaml\n\nParameters ([live]: can be set while running, the '
               'others are read-only):\n' + '\n'.join(
                   f'  {p.name} (default {p.default!r}){" [live]" if p.live else ""}: '
                   f'{p.description}' for p in PARAMS))


def _descriptor(spec: ParamSpec) -> Any:
    """The ``ParameterDescriptor`` of a parameter: static type, range, choices, read-only."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
    from rclpy.parameter import Parameter
    descriptor = ParameterDescriptor(
        name=spec.name, description=spec.description, read_only=not spec.live,
        additional_constraints=spec.constraints(),
        type=Parameter.Type.from_parameter_value(spec.default).value)
    bounded = spec.min_value is not None or spec.max_value is not None
    if bounded and isinstance(spec.default, float):
        descriptor.floating_point_range = [FloatingPointRange(
            from_value=-math.inf if spec.min_value is None else float(spec.min_value),
            to_value=math.inf if spec.max_value is None else float(spec.max_value), step=0.0)]
    elif bounded and isinstance(spec.default, int) and not isinstance(spec.default, bool):
        descriptor.integer_range = [IntegerRange(
            from_value=-2**63 if spec.min_value is None else int(spec.min_value),
            to_value=2**63 - 1 if spec.max_value is None else int(spec.max_value), step=1)]
    return descriptor


def _build_node_class() -> type:
    """Define the node class (imports rclpy, which only the running node needs)."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
    from nav_msgs.msg import Odometry
    from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
    from rclpy.node import Node
    from rclpy.qos import qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import CompressedImage, Image
    from std_msgs.msg import Float32

    class LocalizerNode(Node):
        """Subscribes to cameras + VIO, publishes pose fixes; see the module docstring."""

        def __init__(self) -> None:
            super().__init__('localizer')
            self.settings = self._declare_parameters()
            self._staged: NodeSettings | None = None  # validated, applied after the set
            self.add_on_set_parameters_callback(self._validate_parameter_change)
            self.add_post_set_parameters_callback(self._apply_parameter_change)
            self.localizer, self.cameras = build_localizer(self.settings)
            self.counters = Counters()
            self._lock = threading.Lock()  # guards localizer state between threads
            self.assembler = FrameAssembler(
                len(self.cameras), int(self.settings['sync_slop_s'] * 1e9),
                self.settings['sync_queue_size'])
            self.mailbox = FrameMailbox()
            self._newest_stamp_ns = -1
            self._last_reset_wall = -math.inf
            self._pending_initial: tuple[SE2, np.ndarray, int] | None = None
            reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
            self.pub_fix = self.create_publisher(PoseStamped, '~/pose_fix', reliable)
            self.pub_cov = self.create_publisher(PoseWithCovarianceStamped, '~/pose_fix_cov',
                                                 reliable)
            self.pub_score = self.create_publisher(Float32, '~/match_score', reliable)
            self.pub_filtered = self.create_publisher(PoseWithCovarianceStamped,
                                                      '~/filtered_pose', reliable)
            self.pub_bev = self.create_publisher(Image, '~/bev_image', reliable)
            self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', reliable)
            compressed = self.settings['image_transport'] == 'compressed'
            for index, cam in enumerate(self.cameras):
                topic = cam.topic + ('/compressed' if compressed else '')
                self.create_subscription(CompressedImage if compressed else Image, topic,
                                         lambda msg, i=index: self._on_image(i, msg),
                                         qos_profile_sensor_data)
            self.create_subscription(Odometry, self.settings['odom_topic'], self._on_odom,
                                     qos_profile_sensor_data)
            self.create_subscription(PoseWithCovarianceStamped, 'initialpose',
                                     self._on_initialpose, reliable)
            self.create_timer(self.settings['diagnostics_period_s'], self._publish_diagnostics)
            self._last_wait_log = 0.0
            self._pending_initial = self._configured_initial_pose()
            self._running = True
            self._worker = threading.Thread(target=self._work, name='localizer-worker',
                                            daemon=True)
            self._worker.start()
            self.get_logger().info(
                f'localizer ready: map {self.settings["map_path"]} '
                f'({self.localizer.geo_map.width_px}x{self.localizer.geo_map.height_px} px), '
                f'renderer {self.settings["renderer"]}, cameras '
                f'{[c.topic for c in self.cameras]}, search {self.settings["search_m"]:.0f} m')

        def _declare_parameters(self) -> NodeSettings:
            """Declare every parameter of :data:`PARAMS`; returns the validated settings.

            First untyped, so that a wrong type or value in the params file stops start-up with
            the validator's one-line message (and 200 is taken for 200.0); then again with the
            validated value and the full descriptor: static type, range, choices and read-only
            unless live, so that ``ros2 param set`` refuses what would not be applied.
            """
            values = {spec.name: self.declare_parameter(
                spec.name, spec.default, ParameterDescriptor(dynamic_typing=True)).value
                for spec in PARAMS}
            settings = settings_from_values(values, self.get_fully_qualified_name())
            for spec in PARAMS:
                self.undeclare_parameter(spec.name)
                self.declare_parameter(spec.name, settings[spec.name], _descriptor(spec),
                                       ignore_override=True)
            return settings

        def _validate_parameter_change(self, params: list[Any]) -> SetParametersResult:
            """On-set callback: accept only valid values of live parameters."""
            changes = {p.name: p.value for p in params if p.name in SPECS}
            if not changes:
                return SetParametersResult(successful=True)
            try:
                staged = apply_changes(self.settings, changes)
                self.localizer.check_matcher_update(staged.matcher)
            except (ConfigError, ValueError) as exc:
                return SetParametersResult(successful=False, reason=str(exc))
            self._staged = staged
            return SetParametersResult(successful=True)

        def _apply_parameter_change(self, params: list[Any]) -> None:
            """Post-set callback: hand the validated settings to the localizer between frames."""
            staged, self._staged = self._staged, None
            if staged is None or not any(p.name in SPECS for p in params):
                return
            with self._lock:
                self.localizer.update_matcher(staged.matcher)
                self.settings = staged
            self.get_logger().info('applied ' + ', '.join(
                f'{p.name}={p.value}' for p in params if p.name in SPECS))

        def _configured_initial_pose(self) -> tuple[SE2, np.ndarray, int] | None:
            """(pose, covariance, stamp 0 = "at the first VIO pose") from the parameters."""
            if not self.settings['set_initial_pose']:
                return None
            x, y, yaw = self.settings['initial_pose']
            sigma = np.asarray(self.settings['initial_pose_sigma'])
            return (SE2(x, y, yaw), np.diag(sigma ** 2), 0)

        # --- input (executor thread) -------------------------------------------------------------
        def _check_time(self, stamp_ns: int) -> bool:
            """Reset on a backward jump of message time (a looping bag, a restarted source).

            Returns False for a stale message from before a jump that arrives just after it
            (other topics' messages still in flight): it must neither move the clock forward
            again (a second reset) nor enter the buffers, so it is dropped and counted.
            """
            if (stamp_ns - self._newest_stamp_ns > BACKWARD_JUMP_NS
                    and time.monotonic() - self._last_reset_wall < STALE_WINDOW_S):
                self.counters.dropped_stale += 1
                return False
            if self._newest_stamp_ns - stamp_ns > BACKWARD_JUMP_NS:
                self.get_logger().warning(
                    f'time jumped back by {(self._newest_stamp_ns - stamp_ns) * 1e-9:.1f} s: '
                    'resetting window, buffers and filter')
                self._reset()
                self._newest_stamp_ns = stamp_ns
            else:
                self._newest_stamp_ns = max(self._newest_stamp_ns, stamp_ns)
            return True

        def _reset(self) -> None:
            self._last_reset_wall = time.monotonic()
            with self._lock:
                self.assembler.reset()
                if self.mailbox.clear():
                    self.counters.dropped_reset += 1
                self.localizer.reset()
                self.counters.resets += 1
                # A looping bag restarts at the initial pose: start over from the configured
                # one if there is one; else wait for initialpose again.
                self._pending_initial = self._configured_initial_pose()

        def _on_image(self, index: int, msg: Any) -> None:
            stamp = stamp_to_ns(msg.header.stamp)
            if not self._check_time(stamp):
                return
            for frame in self.assembler.add_image(index, stamp, msg):
                self._offer(frame)

        def _on_odom(self, msg: Any) -> None:
            stamp = stamp_to_ns(msg.header.stamp)
            try:
                pose = pose_to_se2(msg.pose.pose, self.settings['odom_topic'])
            except MessageError as exc:
                self.counters.bad_odom += 1
                self.get_logger().warning(f'dropping odometry: {exc}',
                                          throttle_duration_sec=5.0)
                return
            if not self._check_time(stamp):
                return
            frames = self.assembler.add_odom(stamp, pose)
            self._apply_pending_initial()
            for frame in frames:
                self._offer(frame)

        def _on_initialpose(self, msg: Any) -> None:
            try:
                pose = pose_to_se2(msg.pose.pose, 'initialpose')
            except MessageError as exc:
                self.get_logger().error(f'ignoring initialpose: {exc}')
                return
            if msg.header.frame_id not in ('', self.settings['map_frame']):
                self.get_logger().error(f'ignoring initialpose in frame {msg.header.frame_id!r};'
                                        f' expected {self.settings["map_frame"]!r}')
                return
            c = np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6)[np.ix_([0, 1, 5],
                                                                                  [0, 1, 5])]
            sig = np.asarray(self.settings['initial_pose_sigma'])
            if not np.all(np.isfinite(c)) or np.any(np.diag(c) <= 0):
                c = np.diag(sig ** 2)
            if not self.localizer.geo_map.contains(np.array([pose.x, pose.y])):
                self.get_logger().error(f'ignoring initialpose ({pose.x:.1f}, {pose.y:.1f}): '
                                        'outside the map')
                return
            self._pending_initial = (pose, c, stamp_to_ns(msg.header.stamp))
            self._apply_pending_initial()

        def _apply_pending_initial(self) -> None:
            if self._pending_initial is None:
                return
            pose, cov, stamp = self._pending_initial
            buffer = self.assembler.odom
            newest, oldest = buffer.newest_stamp_ns, buffer.oldest_stamp_ns
            if newest is None:
                return  # wait for the first VIO pose
            if not stamp or stamp - newest > 5 * 1_000_000_000:
                # No stamp, or one from another clock (wall time against a bag): "now".
                odom = buffer.newest_pose
            else:
                # The VIO pose at the initial pose's stamp (the same lookup frames use); None
                # until VIO reaches it.
                odom = buffer.lookup(max(stamp, oldest or stamp))
            if odom is None:
                return
            with self._lock:
                self.localizer.set_pose(pose, odom, cov)
            self._pending_initial = None
            self.get_logger().info(f'initial pose set: x={pose.x:.2f} y={pose.y:.2f} '
                                   f'yaw={math.degrees(pose.yaw):.1f} deg')

        def _offer(self, frame: Frame) -> None:
            self.counters.frames_received += 1
            if self.mailbox.put(frame):
                self.counters.dropped_busy += 1

        # --- processing (worker thread) ----------------------------------------------------------
        def _work(self) -> None:
            while self._running:
                frame = self.mailbox.take()
                if frame is None:
                    continue
                self._process(frame)

        def _process(self, frame: Frame) -> None:
            t0 = time.perf_counter()
            newest_vio = self.assembler.odom.newest_stamp_ns
            if newest_vio is None or frame.stamp_ns - newest_vio > \
                    self.settings['vio_timeout_s'] * 1e9:
                self.counters.dropped_vio_stale += 1
                self.get_logger().warning('VIO is stale: no fixes until vio/odom resumes',
                                          throttle_duration_sec=5.0)
                return
            with self._lock:
                if not self.localizer.initialized:
                    self.counters.dropped_not_initialized += 1
                    now = time.monotonic()
                    if now - self._last_wait_log > 5.0:
                        self._last_wait_log = now
                        self.get_logger().warning(
                            'no initial pose yet: publish one on initialpose (rviz 2D Pose '
                            'Estimate) or set initial_pose and set_initial_pose')
                    return
                try:
                    result = self.localizer.process(frame)
                except ImageDecodeError as exc:
                    self.counters.dropped_decode += 1
                    self.get_logger().warning(f'dropping frame: {exc}',
                                              throttle_duration_sec=5.0)
                    return
                except (NotInitialized, MapError, ValueError) as exc:
                    self.counters.dropped_error += 1
                    self.get_logger().warning(f'dropping frame: {exc}',
                                              throttle_duration_sec=5.0)
                    return
                except Exception as exc:  # noqa: BLE001 - an unexpected error must not end
                    # the worker thread (the node would go silent while looking alive).
                    self.counters.dropped_error += 1
                    self.get_logger().error(f'dropping frame: {type(exc).__name__}: {exc}',
                                            throttle_duration_sec=5.0)
                    return
            self.counters.frames_processed += 1
            self._publish(result)
            self.counters.latency_ms.append(1e3 * (time.perf_counter() - t0))
            del self.counters.latency_ms[:-200]

        # --- output ------------------------------------------------------------------------------
        def _header(self, msg: Any, stamp_ns: int) -> None:
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
            msg.header.frame_id = self.settings['map_frame']

        def _fill_pose(self, pose_msg: Any, pose: SE2) -> None:
            (x, y, z), (qx, qy, qz, qw) = pose_msg_fields(pose)
            pose_msg.position.x, pose_msg.position.y, pose_msg.position.z = x, y, z
            o = pose_msg.orientation
            o.x, o.y, o.z, o.w = qx, qy, qz, qw

        def _publish(self, result: FrameResult) -> None:
            if result.fix is not None and result.fix_covariance is not None:
                self.counters.fixes += 1
                fix = PoseStamped()
                self._header(fix, result.stamp_ns)
                self._fill_pose(fix.pose, result.fix)
                cov = PoseWithCovarianceStamped()
                self._header(cov, result.stamp_ns)
                self._fill_pose(cov.pose.pose, result.fix)
                cov.pose.covariance = covariance6(result.fix_covariance)
                score = Float32()
                score.data = float(result.score)
                self.pub_fix.publish(fix)
                self.pub_cov.publish(cov)
                self.pub_score.publish(score)
            else:
                self.counters.rejected += 1
                reason = result.match.reason if result.match is not None else 'no match'
                self.counters.reasons[reason] = self.counters.reasons.get(reason, 0) + 1
            self.counters.last_score = result.score
            filtered = PoseWithCovarianceStamped()
            self._header(filtered, result.stamp_ns)
            self._fill_pose(filtered.pose.pose, result.filtered)
            filtered.pose.covariance = covariance6(result.filtered_covariance)
            self.pub_filtered.publish(filtered)
            if self.pub_bev.get_subscription_count() > 0:
                bev = result.bev.copy()
                bev[~result.bev_valid] = 0
                image = Image(**image_fields(bev))
                self._header(image, result.stamp_ns)
                image.header.frame_id = self.settings['base_frame']
                self.pub_bev.publish(image)
                self.counters.bev_images += 1

        def _publish_diagnostics(self) -> None:
            c = self.counters
            status = DiagnosticStatus()
            status.name = f'{self.get_fully_qualified_name()}: localization'
            status.hardware_id = 'bevrender_ros'
            lat = sorted(c.latency_ms)
            if self.assembler.odom.newest_stamp_ns is None:
                odom = self.resolve_topic_name(self.settings['odom_topic'])
                status.level, status.message = status.WARN, f'waiting for VIO on {odom}'
            elif not self.localizer.initialized:
                status.level, status.message = status.WARN, 'waiting for an initial pose'
            elif c.dropped_vio_stale and c.frames_processed == 0:
                status.level, status.message = status.WARN, 'VIO stale'
            else:
                status.level, status.message = status.OK, 'localizing'
            sync = self.assembler.sync
            values = {
                # Inputs: images_received = 3 * frames_synchronised + dropped_unsynchronised +
                # images_queued; frames_synchronised = frames_received + dropped_no_odom +
                # frames_waiting_for_vio; frames_received = frames_processed + dropped_*.
                'images_received': sync.stats.received,
                'frames_synchronised': sync.stats.matched_sets,
                'images_queued': sync.queued,
                'frames_waiting_for_vio': self.assembler.pending,
                'frames_received': c.frames_received, 'frames_processed': c.frames_processed,
                'dropped_busy': c.dropped_busy, 'dropped_decode': c.dropped_decode,
                'dropped_not_initialized': c.dropped_not_initialized,
                'dropped_vio_stale': c.dropped_vio_stale, 'dropped_error': c.dropped_error,
                'dropped_reset': c.dropped_reset, 'dropped_stale': c.dropped_stale,
                'dropped_unsynchronised': self.assembler.sync.stats.dropped_unmatched,
                'dropped_no_odom': self.assembler.stats.dropped_no_odom,
                'bad_odometry': c.bad_odom, 'fixes_published': c.fixes,
                'fixes_rejected': c.rejected, 'resets': c.resets,
                'bev_images_published': c.bev_images,
                'last_score': f'{c.last_score:.3f}',
                'latency_ms_median': f'{lat[len(lat) // 2]:.1f}' if lat else 'n/a',
                'rejection_reasons': ', '.join(f'{k}: {v}' for k, v in c.reasons.items()),
            }
            status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
            array = DiagnosticArray()
            array.header.stamp = self.get_clock().now().to_msg()
            array.status = [status]
            self.pub_diag.publish(array)

        def shutdown(self) -> None:
            """Stop the worker thread."""
            self._running = False
            self.mailbox.close()
            self._worker.join(timeout=5.0)

    return LocalizerNode


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``localizer`` executable."""
    argv = sys.argv[1:] if argv is None else argv
    configure_process()  # before torch loads
    if any(a in ('-h', '--help') for a in argv):
        argparse.ArgumentParser(
            prog='localizer', formatter_class=argparse.RawDescriptionHelpFormatter,
            description='BEVRender localizer node. Subscribes to the camera topics of '
                        'cameras_file (sensor_msgs/Image, or CompressedImage) and vio/odom '
                        "(nav_msgs/Odometry), renders a bird's-eye view, matches it against "
                        'the aerial map and publishes ~/pose_fix (PoseStamped), ~/pose_fix_cov '
                        '(PoseWithCovarianceStamped), ~/match_score (Float32), ~/filtered_pose '
                        '(PoseWithCovarianceStamped), ~/bev_image (Image, only when subscribed) '
                        'and /diagnostics.', epilog=HELP_EPILOG).print_help()
        return 0
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from bevrender_ros.dds import use_large_image_profile
    use_large_image_profile()  # before the first participant exists
    rclpy.init(args=argv)
    try:
        node = _build_node_class()()
    except (BevrenderError, ValueError, OSError) as exc:
        print(f'localizer: cannot start: {exc}', file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    except Exception as exc:  # rclpy's parameter exceptions; still a start-up message
        print(f'localizer: cannot start: {type(exc).__name__}: {exc}', file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
