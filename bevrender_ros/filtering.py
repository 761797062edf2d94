"""Temporal filter of the ``map <- odom`` correction from gated registration fixes.

VIO gives ``T_odom_base`` (smooth, drifting); registration gives occasional fixes of
``T_map_base`` with a covariance (noisy, sometimes wrong). The filter estimates the correction
``C = T_map_odom`` so that ``T_map_base = C @ T_odom_base`` (REP-105: map -> odom -> base_link).

State ``c = (x, y, yaw, scale)``: ``C``'s translation and heading (m, m, rad; ROS yaw) and the
factor ``lam`` that turns odometry distances into map distances (``1 / (1 + s)`` for a VIO whose
displacements are ``1 + s`` too long), covariance ``P`` (4, 4) in that order. A vehicle at odom
position ``p_o`` is at ``c_xy + lam R(yaw_c) p_o`` in ``map``; with ``scale_sigma`` 0 (the default
is 3 %) ``lam`` stays 1 with zero variance and ``C`` is the rigid ``T_map_odom``. The correction is
modelled as a random walk driven by VIO drift:

* ``predict``: the drift of the VIO since the last call, ``eps`` in ``base_link`` (forward,
  left, yaw) with variances growing with distance travelled and with time, enters as
  ``C <- C @ (O eps O^-1)`` (the error happens at the vehicle, not at the odom origin), i.e.
  ``P += L Q L^T`` with ``L = [[R(yaw_c) R(yaw_o), -R(yaw_c) J p_o], [0, 0, 1]]``, ``J`` the 90 deg
  rotation, ``p_o`` the odom position. A yaw drift thus turns the correction about the vehicle's
  current position and leaves the current map position's uncertainty unchanged; a scale drift
  (``scale_per_sqrt_m``) likewise stretches the odometry about the current position
  (``dc_xy = -R(yaw_c) p_o dlam``): it changes where future motion takes the vehicle, not where
  it is.
* ``update``: the fix measures ``h(c) = c_xy + lam R(yaw_c) p_o`` (and ``yaw_c + yaw_o`` when
  the fix has a heading covariance): an EKF update with the Jacobian
  ``H = [[I2, lam J R(yaw_c) p_o, R(yaw_c) p_o], [0, 0, 1, 0]]``: the correction's yaw rotates
  and its scale stretches the odom position, so position fixes far apart observe both.
  Outliers: squared Mahalanobis distance of the innovation against a chi-square gate; accepted
  fixes are optionally down-weighted (Huber or Cauchy) by inflating their covariance. Joseph-form
  covariance update.

ROS-free; the localizer uses ``map_pose(odom)`` as the prior of the next search and
``pose_covariance(odom)`` for the matcher's Mahalanobis gate.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any

import numpy as np
from scipy.special import gammaincinv

from bevrender_ros.config_fields import from_known_keys, setting
from bevrender_ros.geometry import SE2, wrap_angle

#: Robust reweighting of accepted fixes.
ROBUST_LOSSES = ('none', 'huber', 'cauchy')
#: A fix heading variance above this (rad^2; a standard deviation beyond 180 deg), or an
#: infinite one, means "heading not measured" (a match reports
#: :data:`~bevrender_ros.match_covariance.UNMEASURED_VARIANCE`): the fix is used as
#: position-only.
UNMEASURED_YAW_ABOVE = math.pi ** 2

_J = np.array([[0.0, -1.0], [1.0, 0.0]])  # d R(a) / d a = J R(a)


def _rot(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


def chi2_quantile(probability: float, dof: int) -> float:
    """Chi-square quantile (inverse CDF) for ``dof`` degrees of freedom."""
    return float(2.0 * gammaincinv(dof / 2.0, probability))


@dataclass(frozen=True)
class FilterConfig:
    """Settings of :class:`CorrectionFilter`; each field's text is its
    :func:`~bevrender_ros.config_fields.setting` description (node parameters ``filter.*``)."""

    # 0.999: 13.8 for 2 dof, 16.3 for 3 dof.
    gate_probability: float = setting(
        0.999, 'Chi-square probability of the Mahalanobis gate: a fix whose innovation falls '
        'outside it is an outlier.', min_value=0.5, max_value=0.999999)
    robust: str = setting(
        'huber', "Reweighting of accepted fixes: 'none', 'huber' or 'cauchy'.",
        choices=ROBUST_LOSSES)
    robust_k: float = setting(
        2.0, 'Scale of the robust loss in Mahalanobis units (sigmas): fixes beyond it are '
        'down-weighted (Huber: weight k / d; Cauchy: 1 / (1 + d^2 / k^2)).', min_value=0.1,
        max_value=100.0)
    # Calibrated on the validation worlds offroad 107 and 130 (bench/calibrate_covariance.py):
    # the simulated VIO's error grows by 0.06-0.12 m / sqrt(m) between 5 and 100 m (a 1-3 %
    # scale error and a random walk), but a scale error is not a random walk: with 0.25 the
    # filtered pose's NEES stays at or below 2.6 (the IPM and network configurations).
    drift_xy_per_sqrt_m: float = setting(
        0.25, 'VIO position random walk per metre travelled, along each axis (m / sqrt(m)); '
        '0.25 gives 2.5 m after 100 m.', min_value=0.0, max_value=10.0)
    drift_yaw_per_sqrt_m: float = setting(
        0.002, 'VIO heading random walk per metre travelled (rad / sqrt(m)).', min_value=0.0,
        max_value=1.0)
    drift_xy_per_sqrt_s: float = setting(
        0.01, 'VIO position random walk per second, also at rest (m / sqrt(s)).',
        min_value=0.0, max_value=10.0)
    drift_yaw_per_sqrt_s: float = setting(
        0.0005, 'VIO heading random walk per second (rad / sqrt(s)).', min_value=0.0,
        max_value=1.0)
    # 3 % and 1e-4 / sqrt(m): better than without on the validation closed loops (long drives
    # 141-143, offroad 131-136; 142 and 131-136 rerun with the jump span, README "The VIO's
    # scale"); 0 switches the scale state off.
    scale_sigma: float = setting(
        0.03, "Standard deviation of the VIO's scale error when the filter starts (fraction of "
        'the distance: 0.02 = 2 %); the filter then estimates the scale from fixes far apart. '
        '0 takes odometry distances as exact.', min_value=0.0, max_value=0.5)
    scale_per_sqrt_m: float = setting(
        1e-4, "Random walk of the VIO's scale error per metre travelled (1 / sqrt(m)); used "
        'only with scale_sigma > 0.', min_value=0.0, max_value=0.1)
    init_sigma_yaw_rad: float = setting(
        0.1, 'Heading standard deviation assumed when the filter starts from a fix without '
        'heading covariance (rad).', min_value=0.001, max_value=3.2)

    def __post_init__(self) -> None:
        if not (0.0 < float(self.gate_probability) < 1.0):
            raise ValueError(f'FilterConfig.gate_probability: expected a number in (0, 1), '
                             f'got {self.gate_probability!r}')
        if self.robust not in ROBUST_LOSSES:
            raise ValueError(f'FilterConfig.robust: expected one of {list(ROBUST_LOSSES)}, '
                             f'got {self.robust!r}')
        for name in ('robust_k', 'init_sigma_yaw_rad'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value > 0 and math.isfinite(value)):
                raise ValueError(f'FilterConfig.{name}: expected a positive number, got {value!r}')
        for name in ('drift_xy_per_sqrt_m', 'drift_yaw_per_sqrt_m', 'drift_xy_per_sqrt_s',
                     'drift_yaw_per_sqrt_s', 'scale_sigma', 'scale_per_sqrt_m'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value >= 0 and math.isfinite(value)):
                raise ValueError(f'FilterConfig.{name}: expected a non-negative number, '
                                 f'got {value!r}')

    @staticmethod
    def from_dict(values: dict[str, Any]) -> FilterConfig:
        """Build from a plain dict; unknown keys raise ``ValueError``."""
        return from_known_keys(FilterConfig, values, 'filter')


class CorrectionFilter:
    """EKF of ``T_map_odom`` (and the VIO's scale) with outlier gating; see the module
    docstring for the model."""

    def __init__(self, config: FilterConfig | None = None) -> None:
        self.config = config or FilterConfig()
        self._gate = {dof: chi2_quantile(self.config.gate_probability, dof) for dof in (2, 3)}
        self._c = np.array([0.0, 0.0, 0.0, 1.0])
        self._p = np.eye(4)
        self._p[3, 3] = self.config.scale_sigma ** 2
        self._initialized = False
        self._last_odom: SE2 | None = None
        #: Accepted / rejected fix counts since construction or the last reset.
        self.n_accepted = 0
        self.n_rejected = 0
        #: Squared Mahalanobis distance of the last fix offered to :meth:`update` (nan before).
        self.last_mahalanobis_sq = math.nan

    # --- state -----------------------------------------------------------------------------
    @property
    def initialized(self) -> bool:
        """Whether the correction has been set (by :meth:`reset` or a first fix)."""
        return self._initialized

    def gate(self, dof: int) -> float:
        """The Mahalanobis gate (squared) for a ``dof``-dimensional fix (2 or 3)."""
        return self._gate[dof]

    @property
    def correction(self) -> SE2:
        """The estimate of ``T_map_odom``'s translation and heading (identity before
        initialisation); with a scale estimate, odom positions are scaled by :attr:`scale`
        before it applies."""
        return SE2(float(self._c[0]), float(self._c[1]), float(self._c[2]))

    @property
    def scale(self) -> float:
        """The factor from odometry to map distances (1 without a scale estimate)."""
        return float(self._c[3])

    @property
    def scale_sigma(self) -> float:
        """Standard deviation of :attr:`scale` (0 without a scale estimate)."""
        return math.sqrt(max(float(self._p[3, 3]), 0.0))

    @property
    def covariance(self) -> np.ndarray:
        """``(3, 3)`` covariance of :attr:`correction` (x, y in m; yaw in rad); a copy."""
        return self._p[:3, :3].copy()

    def implied_correction(self, fix: SE2, odom_pose: SE2) -> np.ndarray:
        """``(2,)`` translation of the correction that puts ``odom_pose`` at ``fix``'s position
        with the filter's heading and scale: ``fix_xy - lam R(yaw_c) odom_xy`` (m)."""
        return self.implied_corrections(np.array([[fix.x, fix.y]]),
                                        np.array([[odom_pose.x, odom_pose.y]]))[0]

    def implied_corrections(self, fix_xy: np.ndarray, odom_xy: np.ndarray) -> np.ndarray:
        """:meth:`implied_correction` of ``K`` fixes at once: ``(K, 2)`` translations (m) for
        ``(K, 2)`` fix positions in ``map`` and odom positions in ``odom`` (m)."""
        return (np.asarray(fix_xy, float)
                - self._c[3] * np.asarray(odom_xy, float) @ _rot(self._c[2]).T)

    def map_pose(self, odom_pose: SE2) -> SE2:
        """Return the filtered ``T_map_base`` for an odometry pose ``T_odom_base``."""
        lam = float(self._c[3])
        if lam != 1.0:
            odom_pose = SE2(lam * odom_pose.x, lam * odom_pose.y, odom_pose.yaw)
        return self.correction @ odom_pose

    def pose_covariance(self, odom_pose: SE2) -> np.ndarray:
        """``(3, 3)`` covariance of :meth:`map_pose` (x, y, yaw in ``map``), from ``P`` alone."""
        h = self._jacobian(odom_pose)
        return h @ self._p @ h.T

    # --- initialisation ----------------------------------------------------------------------
    def reset(self, correction: SE2, covariance: np.ndarray) -> None:
        """Set the correction's translation and heading and their ``(3, 3)`` covariance; the
        scale estimate and its variance are kept (a property of the VIO, not of where the
        vehicle is), uncorrelated with the new correction. Clears the counts."""
        cov = np.asarray(covariance, float)
        if cov.shape != (3, 3):
            raise ValueError(f'correction covariance must be a (3, 3) array, got shape '
                             f'{cov.shape}')
        if not np.all(np.isfinite(cov)) or not all(map(math.isfinite, correction.as_tuple())):
            raise ValueError(f'correction {correction.as_tuple()} or its covariance has '
                             f'non-finite values (diagonal {np.diag(cov).tolist()})')
        self._c[:3] = correction.as_tuple()
        p = np.zeros((4, 4))
        p[:3, :3] = 0.5 * (cov + cov.T)
        p[3, 3] = self._p[3, 3]
        self._p = p
        self._initialized = True
        self.n_accepted = 0
        self.n_rejected = 0
        self.last_mahalanobis_sq = math.nan

    def reset_scale(self) -> None:
        """Forget the scale estimate: back to 1 with variance ``scale_sigma**2``, uncorrelated
        with the correction (a new recording, e.g. time jumped back: the scale learnt on the
        old one must not make the replay of the same data give other fixes)."""
        self._c[3] = 1.0
        self._p[3, :] = 0.0
        self._p[:, 3] = 0.0
        self._p[3, 3] = self.config.scale_sigma ** 2

    def reset_from_pose(self, map_pose: SE2, pose_cov: np.ndarray, odom_pose: SE2) -> None:
        """Initialise from a vehicle pose in ``map`` (e.g. rviz's initial pose) at ``odom_pose``.

        Args:
            map_pose: ``T_map_base``.
            pose_cov: ``(2, 2)`` position or ``(3, 3)`` (x, y, yaw) covariance of ``map_pose``;
                a 2x2 (or an unmeasured heading) gets ``init_sigma_yaw_rad`` for the heading.
            odom_pose: ``T_odom_base`` at the same time.

        The scale estimate is kept; the new correction is correlated with it so that the pose
        covariance at ``odom_pose`` is ``pose_cov`` exactly.
        """
        cov = self._pose_cov3(pose_cov)
        yaw = wrap_angle(map_pose.yaw - odom_pose.yaw)
        lam = float(self._c[3])
        p_o = np.array([odom_pose.x, odom_pose.y])
        # c_xy = f_xy - lam R(c_yaw) p_o, c_yaw = f_yaw - o_yaw: Jacobian w.r.t. (f, lam).
        g = np.zeros((4, 4))
        g[:3, :3] = np.eye(3)
        g[:2, 2] = -lam * _J @ _rot(yaw) @ p_o
        g[:2, 3] = -_rot(yaw) @ p_o
        g[3, 3] = 1.0
        joint = np.zeros((4, 4))
        joint[:3, :3] = cov
        joint[3, 3] = self._p[3, 3]
        xy = np.array([map_pose.x, map_pose.y]) - lam * _rot(yaw) @ p_o
        with np.errstate(over='ignore', invalid='ignore'):  # reset refuses non-finite values
            p = g @ joint @ g.T
        self.reset(SE2(float(xy[0]), float(xy[1]), yaw), p[:3, :3])
        self._p = 0.5 * (p + p.T)
        self._last_odom = odom_pose

    # --- filter steps ------------------------------------------------------------------------
    def predict(self, odom_pose: SE2, dt: float = 0.0, distance_m: float | None = None) -> None:
        """Grow the covariance by the VIO drift since the last odometry pose.

        Args:
            odom_pose: the current ``T_odom_base``.
            dt: time since the last call (s), for the per-second drift.
            distance_m: distance travelled (m); default: straight line from the last odometry
                pose given to :meth:`predict`/:meth:`update`.
        """
        if dt < 0 or (distance_m is not None and distance_m < 0):
            raise ValueError(f'dt and distance_m must be non-negative, got {dt}, {distance_m}')
        last, self._last_odom = self._last_odom, odom_pose
        if not self._initialized:
            return
        if distance_m is None:
            distance_m = 0.0 if last is None else odom_pose.distance_to(last)
        cfg = self.config
        var_xy = cfg.drift_xy_per_sqrt_m ** 2 * distance_m + cfg.drift_xy_per_sqrt_s ** 2 * dt
        var_yaw = (cfg.drift_yaw_per_sqrt_m ** 2 * distance_m
                   + cfg.drift_yaw_per_sqrt_s ** 2 * dt)
        var_scale = cfg.scale_per_sqrt_m ** 2 * distance_m if cfg.scale_sigma > 0.0 else 0.0
        if var_xy == 0.0 and var_yaw == 0.0 and var_scale == 0.0:
            return
        rc = _rot(self._c[2])
        p_o = np.array([odom_pose.x, odom_pose.y])
        lmat = np.zeros((4, 4))  # columns: forward, left, yaw and scale noise at the vehicle
        lmat[:2, :2] = rc @ _rot(odom_pose.yaw)
        lmat[:2, 2] = -self._c[3] * rc @ _J @ p_o
        lmat[2, 2] = 1.0
        lmat[:2, 3] = -rc @ p_o
        lmat[3, 3] = 1.0
        q = np.diag([var_xy, var_xy, var_yaw, var_scale])
        self._p = self._p + lmat @ q @ lmat.T

    def update(self, fix_pose: SE2, fix_cov: np.ndarray, odom_pose: SE2,
               inflation: float = 1.0) -> bool:
        """Fuse one fix; returns whether it passed the gate.

        Args:
            fix_pose: the registration fix ``T_map_base``.
            fix_cov: ``(2, 2)`` position covariance (m^2; the fix heading is then ignored, as it
                is the prior's without a yaw search) or ``(3, 3)`` (x, y, yaw) covariance; a
                heading variance above :data:`UNMEASURED_YAW_ABOVE` (or inf) counts as 2x2.
            odom_pose: ``T_odom_base`` at the fix's stamp; :meth:`predict` runs to it first.
            inflation: factor (>= 1) on ``fix_cov`` in the update only, not in the gate: a fix
                that shares evidence with earlier ones (:mod:`bevrender_ros.integrity`) is
                gated with its honest covariance and fused as the weaker measurement it is.

        The first fix of an uninitialised filter initialises it (and is accepted).
        """
        cov = np.asarray(fix_cov, float)
        if cov.shape == (3, 3) and not cov[2, 2] <= UNMEASURED_YAW_ABOVE:
            cov = cov[:2, :2]  # the heading is unmeasured (e.g. the prior's, without yaw search)
        if cov.shape not in ((2, 2), (3, 3)) or not np.all(np.isfinite(cov)):
            raise ValueError(f'fix covariance must be a finite (2, 2) or (3, 3) array, got '
                             f'{cov.tolist() if cov.size <= 9 else cov.shape}')
        if not (inflation >= 1.0 and math.isfinite(inflation)):
            raise ValueError(f'inflation must be a finite number >= 1, got {inflation!r}')
        if not self._initialized:
            self.reset_from_pose(fix_pose, cov, odom_pose)
            self.n_accepted = 1
            return True
        self.predict(odom_pose)
        dof = cov.shape[0]
        h, innov, d2 = self._innovation(fix_pose, cov, odom_pose)
        self.last_mahalanobis_sq = d2
        if not d2 <= self._gate[dof]:
            self.n_rejected += 1
            return False
        weight = self._robust_weight(math.sqrt(d2))
        r = cov * (inflation / weight)
        s = h @ self._p @ h.T + r
        k = np.linalg.solve(s, h @ self._p).T  # P H^T S^-1 (S, P symmetric)
        self._c = self._c + k @ innov
        self._c[2] = wrap_angle(self._c[2])
        a = np.eye(4) - k @ h
        p = a @ self._p @ a.T + k @ r @ k.T  # Joseph form: stays symmetric positive definite
        self._p = 0.5 * (p + p.T)
        self.n_accepted += 1
        return True

    def within_gate(self, fix_pose: SE2, fix_cov: np.ndarray, odom_pose: SE2) -> bool:
        """Whether :meth:`update` would pass the position fix ``fix_pose`` (``(2, 2)``
        covariance, m^2) at ``odom_pose`` (the filter already predicted to it); changes
        nothing."""
        if not self._initialized:
            return True
        cov = np.asarray(fix_cov, float)[:2, :2]
        return self._innovation(fix_pose, cov, odom_pose)[2] <= self._gate[2]

    # --- helpers -----------------------------------------------------------------------------
    def _innovation(self, fix_pose: SE2, cov: np.ndarray, odom_pose: SE2
                    ) -> tuple[np.ndarray, np.ndarray, float]:
        """The measurement Jacobian ``(dof, 4)``, the innovation ``(dof,)`` and its squared
        Mahalanobis distance under the filter's and ``cov``'s ``(dof, dof)`` covariance."""
        dof = cov.shape[0]
        h = self._jacobian(odom_pose)[:dof]
        pred = self.map_pose(odom_pose)
        innov = np.array([fix_pose.x - pred.x, fix_pose.y - pred.y,
                          wrap_angle(fix_pose.yaw - pred.yaw)])[:dof]
        s = h @ self._p @ h.T + cov
        return h, innov, float(innov @ np.linalg.solve(s, innov))

    def _jacobian(self, odom_pose: SE2) -> np.ndarray:
        """d(C @ O)/dc: (3, 4), rows (x, y, yaw) of the map pose, columns (x, y, yaw, scale)."""
        rp = _rot(self._c[2]) @ np.array([odom_pose.x, odom_pose.y])
        h = np.zeros((3, 4))
        h[:3, :3] = np.eye(3)
        h[:2, 2] = self._c[3] * _J @ rp
        h[:2, 3] = rp
        return h

    def _robust_weight(self, d: float) -> float:
        k = self.config.robust_k
        if self.config.robust == 'huber':
            return 1.0 if d <= k else k / d
        if self.config.robust == 'cauchy':
            return 1.0 / (1.0 + (d / k) ** 2)
        return 1.0

    def _pose_cov3(self, cov: np.ndarray) -> np.ndarray:
        cov = np.asarray(cov, float)
        if cov.shape == (3, 3) and cov[2, 2] <= UNMEASURED_YAW_ABOVE:
            return cov
        if cov.shape == (3, 3):
            cov = cov[:2, :2]
        if cov.shape == (2, 2):
            out = np.zeros((3, 3))
            out[:2, :2] = cov
            out[2, 2] = self.config.init_sigma_yaw_rad ** 2
            return out
        raise ValueError(f'pose covariance must be (2, 2) or (3, 3), got shape {cov.shape}')


__all__ = ['CorrectionFilter', 'FilterConfig', 'ROBUST_LOSSES', 'UNMEASURED_YAW_ABOVE',
           'chi2_quantile']
