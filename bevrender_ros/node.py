"""The ``localizer`` ROS 2 node: a thin rclpy layer over :mod:`bevrender_ros.localizer`.

Threads: the executor thread only files incoming messages (camera sync, VIO buffer) and never
decodes or renders; one worker thread localizes the complete frames. When frames arrive faster
than they are processed, the waiting frame is replaced by the newer one and counted as dropped
(``dropped_busy``), so no queue grows; ``frame_queue_size`` > 1 lets that many wait instead
(bag replays that must localize every frame). The parameters' rclpy side is
:mod:`bevrender_ros.node_parameters`; everything that does not need rclpy lives in the core
(:mod:`bevrender_ros.pipeline`, ``input_guard``, ``time_policy``, ``diagnostics``).
"""

from __future__ import annotations

import argparse
import functools
import math
import sys
import threading
import time
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.context import Context
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import Float32

from bevrender_ros.diagnostics import status_report
from bevrender_ros.errors import BevrenderError
from bevrender_ros.frames import Frame, FrameAssembler
from bevrender_ros.geometry import SE2
from bevrender_ros.images import ImageDecodeError, image_fields
from bevrender_ros.localizer import FrameResult, NotInitialized
from bevrender_ros.maps import MapError
from bevrender_ros.messages import pose_tilt
from bevrender_ros.input_guard import (check_image_header, checked_covariance6,
                                       checked_initialpose, checked_pose, checked_stamp,
                                       EntryGuard, finite_pose, InputLimits, SpeedGate)
from bevrender_ros.runtime import (configure_process, one_line, params_file_problem,
                                   shut_down_quietly)
from bevrender_ros.node_parameters import declare_parameters, HELP_EPILOG
from bevrender_ros.params import apply_changes, ConfigError, NodeSettings, SPECS
from bevrender_ros.pipeline import (build_localizer, Counters, covariance6, FrameMailbox,
                                    pose_msg_fields, terrain_description)
from bevrender_ros.time_policy import (after_reset, anchor_odom, Decision, grown,
                                       InitialPoseRequest, InputClock, JUMP_NS, late_vio_warning)

#: VIO subscription: best effort like the sensor-data profile (it matches reliable and
#: best-effort publishers alike) but 100 deep instead of 5, so a VIO at 200 Hz survives half a
#: second in which the executor thread does not take messages. Every VIO message lost changes
#: the interpolated VIO pose of the frames beside it (counted in ``odometry_received``).
VIO_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                     reliability=ReliabilityPolicy.BEST_EFFORT)


class LocalizerNode(Node):
    """Subscribes to cameras + VIO, publishes pose fixes; see the module docstring.

    Args:
        context: the rclpy context (default: the global one ``rclpy.init`` made).
    """

    def __init__(self, context: Context | None = None) -> None:
        super().__init__('localizer', context=context)
        self.settings = declare_parameters(self)
        self._staged: NodeSettings | None = None  # validated, applied after the set
        self.add_on_set_parameters_callback(self._validate_parameter_change)
        self.add_post_set_parameters_callback(self._apply_parameter_change)
        self.localizer, self.cameras = build_localizer(self.settings)
        self.counters = Counters()
        self._lock = threading.Lock()  # guards localizer state between threads
        self.assembler = FrameAssembler(
            len(self.cameras), int(self.settings['sync_slop_s'] * 1e9),
            self.settings['sync_queue_size'])
        self.mailbox = FrameMailbox(self.settings['frame_queue_size'])
        self._init_input_policy()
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
                                     functools.partial(self._on_image, index),
                                     qos_profile_sensor_data)
        self.create_subscription(Odometry, self.settings['odom_topic'], self._on_odom,
                                 VIO_QOS)
        self.create_subscription(PoseWithCovarianceStamped, 'initialpose',
                                 self._on_initialpose, reliable)
        # On the steady clock: under use_sim_time a paused or finished bag stops /clock, and a
        # ROS-time timer with it, while the worker may still be working off queued frames.
        self.create_timer(self.settings['diagnostics_period_s'], self._on_diagnostics_timer,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._last_wait_log = 0.0
        self._pending_initial = self._configured_initial_pose()
        if self._pending_initial is not None:
            self.localizer.warm_up(self._pending_initial.pose)
        self._running = True
        self._worker = threading.Thread(target=self._work, name='localizer-worker',
                                        daemon=True)
        self._worker.start()
        self.get_logger().info(
            f'localizer ready: map {self.settings["map_path"]} '
            f'({self.localizer.geo_map.width_px}x{self.localizer.geo_map.height_px} px), '
            f'renderer {self.settings["renderer"]}, cameras '
            f'{[c.topic for c in self.cameras]}, search {self.settings["search_m"]:.0f} m, '
            f'ground {terrain_description(self.settings, self.localizer)}')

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
            self.localizer.update_matcher(staged.matcher, staged.finder)
            self.settings = staged
        self.get_logger().info('applied ' + ', '.join(
            f'{p.name}={p.value}' for p in params if p.name in SPECS))

    def _configured_initial_pose(self) -> InitialPoseRequest | None:
        """``initial_pose`` as a request tied to ``initial_pose_stamp`` (0: the first image's
        stamp); ConfigError when it lies outside the map."""
        if not self.settings['set_initial_pose']:
            return None
        x, y, yaw = self.settings['initial_pose']
        if not self.localizer.geo_map.contains(np.array([x, y])):
            raise ConfigError(f'parameter initial_pose: ({x:.1f}, {y:.1f}) is outside the '
                              'map')
        sigma = np.asarray(self.settings['initial_pose_sigma'])
        stamp_s = self.settings['initial_pose_stamp']
        return InitialPoseRequest(SE2(x, y, yaw), np.diag(sigma ** 2),
                                  'stamp' if stamp_s > 0 else 'first_image',
                                  int(round(stamp_s * 1e9)), 'initial_pose')

    def _init_input_policy(self) -> None:
        """The entry guard, the input clock, the plausibility limits (ROS-free policy)."""
        logger = self.get_logger()
        self.guard = EntryGuard(self.counters, logger.warning, logger.error)
        self.limits = InputLimits(self.settings['max_position_m'],
                                  self.settings['max_vio_speed_mps'],
                                  self.settings['quaternion_norm_tolerance'])
        self.input_clock = InputClock(len(self.cameras) + 1)  # streams: cameras, then VIO
        self.speed_gate = SpeedGate(self.limits.max_speed_mps)
        self._pending_initial = None  # then _configured_initial_pose() in __init__
        self._last_filtered: tuple[SE2, np.ndarray] | None = None
        self._first_image_ns: int | None = None
        self._first_odom_ns: int | None = None
        self._last_wait_log = 0.0
        if self.get_parameter('use_sim_time').value:
            from rclpy.clock import JumpThreshold
            from rclpy.duration import Duration
            self._jump_handle = self.get_clock().create_jump_callback(
                JumpThreshold(min_forward=None, min_backward=Duration(nanoseconds=-JUMP_NS),
                              on_clock_change=False),
                post_callback=self._on_clock_jump)

    def _stream_name(self, stream: int) -> str:
        return (self.cameras[stream].topic if stream < len(self.cameras)
                else self.settings['odom_topic'])

    # --- input (executor thread) -------------------------------------------------------------
    def _on_image(self, index: int, msg: Any) -> None:
        topic = self._stream_name(index)
        with self.guard.entry(topic):
            stamp = checked_stamp(msg.header.stamp, topic, 'images_rejected')
            check_image_header(msg, self.cameras[index], topic)
            self._admit(index, stamp, msg)

    def _on_odom(self, msg: Any) -> None:
        topic = self.settings['odom_topic']
        self.counters.odometry_received += 1
        with self.guard.entry(topic):
            stamp = checked_stamp(msg.header.stamp, topic, 'bad_odom')
            pose = checked_pose(msg.pose.pose, topic, self.limits, 'bad_odom',
                                'odometry_out_of_bounds')
            checked_covariance6(msg.pose.covariance, topic, 'odometry_bad_covariance')
            self._admit(len(self.cameras), stamp, (pose, pose_tilt(msg.pose.pose)))

    def _admit(self, stream: int, stamp_ns: int, payload: Any) -> None:
        """Pass a message through the input clock; use what it releases."""
        decision = self.input_clock.offer(stream, stamp_ns, payload, time.monotonic())
        self._follow(decision, f'every input ({self._stream_name(stream)} last)')

    def _follow(self, decision: Decision, evidence: str) -> None:
        if decision.dropped:
            self.counters.dropped_stale += decision.dropped
            if self.guard.throttle.ready('dropped_stale'):
                self.get_logger().warning(
                    f'dropped {decision.dropped} message(s) stamped more than '
                    f'{JUMP_NS * 1e-9:.0f} s off the input clock that no other input '
                    'confirmed (stray stamps or leftovers from before a jump) '
                    '[dropped_stale]')
        if decision.kind == 'jump_back':
            self._reset(decision, evidence)
        elif decision.kind == 'jump_forward':
            self.counters.clock_jumps_forward += 1
            self.get_logger().warning(
                f'time jumped forward by {decision.jump_ns * 1e-9:.1f} s on {evidence}: '
                'following it (frames across the jump are dropped)')
        for held in decision.release:
            with self.guard.entry(self._stream_name(held.stream)):
                self._use(held.stream, held.stamp_ns, held.payload)

    def _use(self, stream: int, stamp_ns: int, payload: Any) -> None:
        """A message on the clock: into the camera sync or the VIO buffer."""
        if stream < len(self.cameras):
            if self._first_image_ns is None:
                self._first_image_ns = stamp_ns
                self._warn_if_vio_late()
            frames = self.assembler.add_image(stream, stamp_ns, payload)
        else:
            topic = self.settings['odom_topic']
            pose, tilt = payload
            if self.speed_gate.check(stamp_ns, pose, topic):
                self._vio_jumped(pose)
            if self._first_odom_ns is None:
                self._first_odom_ns = stamp_ns
                self._warn_if_vio_late()
            frames = self.assembler.add_odom(stamp_ns, pose, tilt)
        self._apply_pending_initial()
        for frame in frames:
            self._offer(frame)

    def _warn_if_vio_late(self) -> None:
        if self._first_image_ns is not None and self._first_odom_ns is not None:
            line = late_vio_warning(self._first_image_ns, self._first_odom_ns)
            if line:
                self.get_logger().warning(line)

    def _vio_jumped(self, pose: SE2) -> None:
        """The VIO re-initialised (consistent poses far from the old track)."""
        self.counters.vio_jumps += 1
        with self._lock:
            self.assembler.odom.clear()  # never interpolate across the jump
            if self._last_filtered is not None and self.localizer.initialized:
                last, cov = self._last_filtered
                self._pending_initial = InitialPoseRequest(
                    last, grown(cov, np.asarray(self.settings['initial_pose_sigma'])),
                    'newest', source='last filtered pose')
        self.get_logger().warning(
            f'VIO jumped to ({pose.x:.1f}, {pose.y:.1f}) and stays there: taking it as a VIO '
            're-initialisation; re-anchoring the last filtered pose [vio_jumps]')

    def _on_clock_jump(self, jump: Any) -> None:
        """/clock went back under use_sim_time: the evidence for a reset."""
        with self.guard.entry('/clock'):
            now = self.get_clock().now().nanoseconds
            current = self.input_clock.clock_ns()
            if current is not None and abs(current - now) <= JUMP_NS:
                return  # the inputs already jumped (and reset) together
            self._follow(self.input_clock.restart_at(now, time.monotonic()), '/clock')

    def _reset(self, decision: Decision, evidence: str) -> None:
        with self._lock:
            self.assembler.reset()
            self.counters.dropped_reset += self.mailbox.clear()
            self.localizer.reset()
            self.speed_gate.reset()
            self.counters.resets += 1
            request, line = after_reset(
                decision.start_ns, self.input_clock.first_stamp_ns,
                self._configured_initial_pose(), self._last_filtered,
                self._pending_initial, np.asarray(self.settings['initial_pose_sigma']))
            self._pending_initial = request
            self._last_filtered = None
            self._first_image_ns = self._first_odom_ns = None
            self.counters.last_reset = line
        self.get_logger().warning(
            f'time jumped back by {-decision.jump_ns * 1e-9:.1f} s on {evidence}: reset '
            f'window, buffers and filter; {line}')

    def _on_initialpose(self, msg: Any) -> None:
        with self.guard.entry('initialpose'):
            pose, cov, stamp = checked_initialpose(
                msg, self.settings['map_frame'], self.localizer.geo_map.contains,
                self.limits, np.asarray(self.settings['initial_pose_sigma']))
            self._pending_initial = InitialPoseRequest(
                pose, cov, 'stamp' if stamp else 'newest', stamp, 'initialpose')
            self.localizer.warm_up(pose)  # while VIO reaches the pose's stamp
            self._apply_pending_initial()

    def _apply_pending_initial(self) -> None:
        request = self._pending_initial
        if request is None:
            return
        anchored = anchor_odom(request, self.assembler.odom, self._first_image_ns)
        if anchored is None:
            return  # VIO has not reached the stamp yet
        self._pending_initial = None
        if anchored.warning:
            self.get_logger().warning(anchored.warning)
        try:
            with self._lock:
                self.localizer.set_pose(request.pose, anchored.odom, request.covariance)
        except ValueError as exc:  # nothing was changed (Localizer.set_pose is atomic)
            self.counters.initialpose_rejected += 1
            self.get_logger().error(f'refused {request.source}: {exc} '
                                    '[initialpose_rejected]')
            return
        pose = request.pose
        self.get_logger().info(f'initial pose set from {request.source}: x={pose.x:.2f} '
                               f'y={pose.y:.2f} yaw={math.degrees(pose.yaw):.1f} deg at '
                               f'{anchored.stamp_ns * 1e-9:.3f} s')

    def _offer(self, frame: Frame) -> None:
        self.counters.frames_received += 1
        if self.mailbox.put(frame):
            self.counters.dropped_busy += 1

    def _on_diagnostics_timer(self) -> None:
        with self.guard.entry('diagnostics timer'):
            self._publish_diagnostics()

    # --- processing (worker thread) ----------------------------------------------------------
    def _work(self) -> None:
        while self._running:
            with self.guard.entry('worker'):
                frame = self.mailbox.take()
                if frame is not None:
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
            if finite_pose(result.filtered):
                self._last_filtered = (result.filtered, result.filtered_covariance)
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
        fix_ok = (result.fix is not None and result.fix_covariance is not None
                  and finite_pose(result.fix) and bool(np.all(np.isfinite(
                      result.fix_covariance))))
        if result.fix is not None and not fix_ok:
            self._suppress('fix', result)
        if fix_ok:
            assert result.fix is not None and result.fix_covariance is not None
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
            reason = result.rejection or 'no match'
            self.counters.reasons[reason] = self.counters.reasons.get(reason, 0) + 1
        self.counters.last_score = result.score
        if not finite_pose(result.filtered):
            self._suppress('filtered pose', result)
            return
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

    def _suppress(self, what: str, result: FrameResult) -> None:
        self.counters.outputs_non_finite += 1
        if self.guard.throttle.ready(f'non-finite {what}'):
            self.get_logger().error(f'not publishing a non-finite {what} at '
                                    f'{result.stamp_ns * 1e-9:.3f} s [outputs_non_finite]')

    def _publish_diagnostics(self) -> None:
        odom_topic = self.resolve_topic_name(self.settings['odom_topic'])
        report = status_report(self.counters, self.assembler, self.input_clock,
                               self.localizer, odom_topic)
        status = DiagnosticStatus()
        status.name = f'{self.get_fully_qualified_name()}: localization'
        status.hardware_id = 'bevrender_ros'
        status.level = {'OK': status.OK, 'WARN': status.WARN}.get(report.level, status.ERROR)
        status.message = report.message
        status.values = [KeyValue(key=k, value=v) for k, v in report.values.items()]
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [status]
        self.pub_diag.publish(array)

    def shutdown(self) -> None:
        """Stop the worker thread."""
        self._running = False
        self.mailbox.close()
        self._worker.join(timeout=5.0)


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
    problem = params_file_problem(argv)
    if problem:
        print(f'localizer: cannot start: {problem}', file=sys.stderr)
        return 2
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from bevrender_ros.dds import use_large_image_profile
    use_large_image_profile()  # before the first participant exists
    try:
        rclpy.init(args=argv)
    except Exception as exc:  # noqa: BLE001 - rcl's argument / params-file errors (RCLError)
        print(f'localizer: cannot start: {one_line(exc)}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    try:
        node = LocalizerNode()
    except (BevrenderError, ValueError, OSError) as exc:
        print(f'localizer: cannot start: {exc}', file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    except KeyboardInterrupt:
        rclpy.try_shutdown()
        return 130
    except Exception as exc:  # rclpy's parameter exceptions; still a start-up message
        print(f'localizer: cannot start: {type(exc).__name__}: {exc}', file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:  # noqa: BLE001 - see below
        # A SIGINT between two spins shuts the context down under the executor, which then
        # fails to build its wait set (RCLError) instead of raising ExternalShutdownException:
        # that is the ordinary shutdown. An error while the context is still valid is a bug.
        if rclpy.ok():
            raise
    finally:
        shut_down_quietly([node.shutdown, node.destroy_node, rclpy.try_shutdown])
    return 0


if __name__ == '__main__':
    sys.exit(main())
