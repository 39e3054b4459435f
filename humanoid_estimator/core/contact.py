"""Contact detection from foot wrenches: a Schmitt trigger on the normal force with a dwell time.

Shared by the estimators (``ins`` and ``dynamics``). ROS-free.

A foot enters contact when its normal force stays above ``contact.on_threshold`` times the robot
weight for at least ``contact.min_dwell`` seconds, and leaves it when the force stays below
``contact.off_threshold`` times the weight for as long. Between the thresholds the state holds
(hysteresis), so noise around one threshold cannot make the state chatter.

``support_variance`` is the estimators' shared model of what a single support adds to the
pose of the sole left in contact (``contact.support_*``), and ``SoleCompliance`` their
model of a loaded sole: its tilt under its torque and its sinking under its normal force
(``contact.sole_*_compliance``), and its creep (``contact.sole_*creep``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from humanoid_estimator.core.config import Config
from humanoid_estimator.core.measurements import WrenchSample
from humanoid_estimator.core.robot import FEET, RobotModel


@dataclass
class _FootTrigger:
    """Schmitt-trigger state of one foot."""

    state: bool = False
    pending_since: float | None = None   # stamp at which the current crossing started [s]
    force: float = 0.0                   # last accepted normal force [N]
    t: float = -math.inf                 # stamp of the last accepted wrench [s]


class ContactDetector:
    """Per-foot contact state from the normal force, with hysteresis and minimum dwell.

    Args:
        robot: The robot model (mass [kg] and gravity [m/s^2] give the weight).
        config: Config with contact.on_threshold, contact.off_threshold (fractions of the
            weight) and contact.min_dwell [s].

    Attributes:
        on_force: Normal force above which a foot enters contact [N].
        off_force: Normal force below which a foot leaves contact [N].
        min_dwell: Time a crossing must persist before the state changes [s].
        anchor_force: Normal force from which a foot in contact is loaded enough to anchor
            the estimators' kinematics (``loaded``) [N].
        rejected: Wrenches ignored (non-finite force or time, or a stamp older than the
            foot's previous one).

    """

    def __init__(self, robot: RobotModel, config: Config):
        weight = robot.mass * robot.gravity
        self.on_force = float(config['contact.on_threshold']) * weight
        self.off_force = float(config['contact.off_threshold']) * weight
        self.min_dwell = float(config['contact.min_dwell'])
        self.anchor_force = float(config['contact.anchor_threshold']) * weight
        self.rejected = 0
        self._feet = {foot: _FootTrigger() for foot in FEET}
        self._state = {foot: False for foot in FEET}

    @property
    def state(self) -> dict[str, bool]:
        """Return the contact state of each foot ('left'/'right' -> in contact), a copy."""
        return dict(self._state)

    def in_contact(self, foot: str) -> bool:
        """Return True when ``foot`` is in contact."""
        return self._feet[foot].state

    def loaded(self, foot: str) -> bool:
        """Return True when ``foot`` is in contact and carries at least ``anchor_force``.

        A foot touches down heel or toe first and rolls flat while its load builds up: the
        contact state (early, what the robot's controller wants) is not yet a sole that stays
        put. The estimators start a stance anchor only once the foot is loaded, and keep it
        until the contact ends.
        """
        trig = self._feet[foot]
        return trig.state and trig.force >= self.anchor_force

    def normal_force(self, foot: str) -> float:
        """Return the last accepted normal force of ``foot`` [N] (0 before any wrench)."""
        return self._feet[foot].force

    def update(self, wrench: WrenchSample) -> bool:
        """Feed one wrench and return True when the foot's contact state changed.

        Args:
            wrench: Ground-on-foot wrench in the sole frame; force[2] is the normal force [N].

        Returns:
            True when this sample switched the foot into or out of contact.

        Raises:
            KeyError: ``wrench.foot`` is neither 'left' nor 'right'.

        """
        return self.update_force(wrench.foot, wrench.t, wrench.force[2])

    def update_force(self, foot: str, t: float, fz: float) -> bool:
        """Feed one normal force (``update`` without the wrench) and return whether it switched.

        Args:
            foot: 'left' or 'right'.
            t: Stamp of the wrench [s].
            fz: Normal force [N].

        Returns:
            True when this sample switched the foot into or out of contact.

        Raises:
            KeyError: ``foot`` is neither 'left' nor 'right'.

        """
        trig = self._feet[foot]
        fz = float(fz)
        t = float(t)
        if not (math.isfinite(fz) and math.isfinite(t)) or t < trig.t:
            self.rejected += 1
            return False
        trig.force = fz
        trig.t = t
        crossing = fz < self.off_force if trig.state else fz > self.on_force
        if not crossing:
            trig.pending_since = None
            return False
        if trig.pending_since is None:
            trig.pending_since = t
        if t - trig.pending_since < self.min_dwell:
            return False
        trig.state = not trig.state
        trig.pending_since = None
        self._state[foot] = trig.state
        return True

    def set_state(self, foot: str, state: bool) -> None:
        """Force the contact state of ``foot`` (e.g. an assumption at start-up)."""
        trig = self._feet[foot]
        trig.state = bool(state)
        trig.pending_since = None
        self._state[foot] = trig.state

    def reset(self) -> None:
        """Forget every foot's state: all feet out of contact, no pending crossing."""
        for foot in self._feet:
            self._feet[foot] = _FootTrigger()
            self._state[foot] = False


def kinematics_sd(config: Config) -> np.ndarray:
    """Return the model error of a sole pose from leg kinematics, as standard deviations (6,).

    On top of the encoder noise through the leg Jacobians, in the sole frame: position [m]
    in the sole plane (x2, ``contact.kinematics_noise``) and along its normal
    (``contact.kinematics_vertical_noise``), then rotation [rad] (x3,
    ``contact.kinematics_rotation_noise``).
    """
    horizontal = float(config['contact.kinematics_noise'])
    return np.array([horizontal, horizontal, float(config['contact.kinematics_vertical_noise'])]
                    + [float(config['contact.kinematics_rotation_noise'])] * 3)


def kinematics_noise_block(R: np.ndarray, var: np.ndarray) -> np.ndarray:
    """Return the model noise of one sole pose as a 6 x 6 covariance, position rows turned.

    Args:
        R: Rotation from the sole frame into the frame of the position rows (3, 3).
        var: ``kinematics_sd(config) ** 2`` (6,): sole-frame variances.

    Returns:
        blockdiag(R diag(var[:3]) R^T, diag(var[3:])).

    """
    out = np.zeros((6, 6))
    out[:3, :3] = (R * var[:3]) @ R.T
    out[3:, 3:] = np.diag(var[3:])
    return out


def support_variance(config: Config) -> np.ndarray:
    """Return the variance of the robot's slip over one single support (x, y, yaw).

    When a foot lifts off, the sole left on the ground carries the robot alone: it creeps
    under the lateral force that moves the centre of mass over it and twists about its normal
    under the torque of the swing, until the next touch-down shares the load again. The robot
    moves with it, slowly (about a millimetre per second on the simulated Talos), so the IMU
    cannot tell, and leg kinematics cannot either (the sole is the reference they measure
    from); the next touch-down freezes the error into the new contact. The odometry of a
    walking robot thus loses its position and yaw once per step, in exactly the directions
    leg-inertial odometry cannot observe (world x, y and yaw about gravity; see
    core/observability.py). The estimators model it as such: at each lift-off, process noise
    on those directions of the whole state (base and stance soles moved together, the yaw
    about the stance sole), not as a random walk per second of stance, which a robot
    standing on both feet (no single support) would accumulate too, and not as variance of
    the stance sole alone, which the filter would attribute to the sole and learn away
    against the base.

    Returns:
        Variances (3,): horizontal translation along world x and y [m^2], rotation about
        world z [rad^2].

    """
    h2 = float(config['contact.support_slip_std']) ** 2
    y2 = float(config['contact.support_twist_std']) ** 2
    return np.array([h2, h2, y2])


# SoleCompliance's arrays, laid end to end in one float64 array (``storage``): per foot in
# FEET order the patch rotation (2, 3, 3), the patch offset (2, 3) and the creep rates (2, 3).
SOLE_STORAGE = len(FEET) * (9 + 3 + 3)
# The entries of the creep twist (linear x, y; angular z) that the rates (v_x, v_y, w_z) fill.
_CREEP_ROWS = np.array([0, 1, 5])


class SoleCompliance:
    """What a loaded sole does under its wrench: it tilts (compliance) and slides (creep).

    - Compliance: a sole pressed onto the ground by a wrench with torque ``tau`` (ground on
      sole, sole frame) tilts relative to the ground patch it stands on by ``-c * tau`` about
      its own x and y axes (``contact.sole_roll_compliance``, ``contact.sole_pitch_compliance``):
      the side carrying more of the load sinks further into a rubber pad or a soft contact.
      Within one stance the torque travels with the centre of pressure, so a model of a rigid
      sole sees the sole rock by tenths of a milliradian and blames the base. Both estimators
      keep the ground patch in their state and map the sole that the leg kinematics give onto
      it: ``R_patch = R_sole exp3(c * tau)``.
    - Sinking: the normal force ``f_n`` presses the sole into the pad by ``c_n * f_n`` along
      its normal (``contact.sole_normal_compliance``): the patch surface is that far above the
      sole frame, ``p_patch = p_sole + R_sole (0, 0, c_n f_n)``. A model of a rigid sole sees
      the sole sink by about a tenth of a millimetre as it takes the robot's weight.
    - Creep: under the tangential force ``f_t`` and the torque about its normal ``tau_z`` the
      patch itself slides, at ``-k f_t`` in the sole plane and turns at ``-k_z tau_z`` about the
      normal (``contact.sole_creep``, ``contact.sole_twist_creep``): the viscous part of a
      rubber pad's friction, and exactly how MuJoCo's soft friction constraints behave. The
      estimators move their stance soles by this twist every step; what is left is the slip
      noise (``contact.support_*``, the random walks).

    Args:
        config: Estimator config.
        storage: Float64 array of ``SOLE_STORAGE`` entries to keep ``patches``, ``offsets``
            and ``rates`` in (e.g. a view of an estimator's buffer, for its kernels);
            allocated when None.

    Attributes:
        patches: Per foot (FEET order), the rotation X of the patch in the sole frame
            (2, 3, 3).
        offsets: Per foot, the patch's placement in the sole frame, (0, 0, c_n f_n) [m]
            (2, 3).
        rates: Per foot, the creep rates (v_x, v_y [m/s], w_z [rad/s]) (2, 3).

    """

    def __init__(self, config: Config, storage: np.ndarray | None = None):
        self._cx = float(config['contact.sole_roll_compliance'])
        self._cy = float(config['contact.sole_pitch_compliance'])
        self._cn = float(config['contact.sole_normal_compliance'])
        self.k = float(config['contact.sole_creep'])
        self.k_z = float(config['contact.sole_twist_creep'])
        self.enabled = self._cx > 0.0 or self._cy > 0.0 or self._cn > 0.0
        self.creep_enabled = self.k > 0.0 or self.k_z > 0.0
        # Per foot, as floats (a wrench arrives every tick): the torque about x and y whose
        # patch rotation is pending.
        self._tilt = {foot: (0.0, 0.0) for foot in FEET}
        self._stale = {foot: False for foot in FEET}
        if storage is None:
            storage = np.zeros(SOLE_STORAGE)
        n = len(FEET)
        self.patches = storage[:9 * n].reshape(n, 3, 3)
        self.patches[:] = np.eye(3)
        self.offsets = storage[9 * n:12 * n].reshape(n, 3)
        self.offsets[:] = 0.0
        self.rates = storage[12 * n:15 * n].reshape(n, 3)
        self.rates[:] = 0.0
        self._patch = {foot: self.patches[k] for k, foot in enumerate(FEET)}
        self._offset = {foot: self.offsets[k] for k, foot in enumerate(FEET)}
        self._rate = {foot: self.rates[k] for k, foot in enumerate(FEET)}
        self._creep = {foot: np.zeros(6) for foot in FEET}
        self._work = np.zeros(3)

    def reset(self) -> None:
        """Forget the wrenches: rigid, still soles until the next wrench of each foot."""
        for foot in FEET:
            self._tilt[foot] = (0.0, 0.0)
            self._stale[foot] = False
            self._patch[foot][:] = np.eye(3)
            self._offset[foot][2] = 0.0
            self._rate[foot][:] = 0.0

    def set_wrench(self, foot: str, force: np.ndarray, torque: np.ndarray) -> None:
        """Take an accepted (finite) wrench of ``foot`` [N, N m, sole frame]."""
        self.set_wrench_values(foot, float(force[0]), float(force[1]), float(force[2]),
                               float(torque[0]), float(torque[1]), float(torque[2]))

    def set_wrench_values(self, foot: str, fx: float, fy: float, fz: float, tx: float,
                          ty: float, tz: float) -> None:
        """Take an accepted (finite) wrench of ``foot`` given as floats (``set_wrench``).

        Args:
            foot: 'left' or 'right'.
            fx: Force along the sole's x [N].
            fy: Force along the sole's y [N].
            fz: Normal force [N].
            tx: Torque about the sole's x [N m].
            ty: Torque about the sole's y [N m].
            tz: Torque about the sole's normal [N m].

        """
        if self.enabled:
            # The torque about x and y; the patch rotation is refreshed when it changed.
            tilt = (tx, ty)
            if tilt != self._tilt[foot]:
                self._tilt[foot] = tilt
                self._stale[foot] = True
            # A sole pulled off the ground (a negative reading) does not rise out of it.
            self._offset[foot][2] = self._cn * max(fz, 0.0)
        if self.creep_enabled:
            k = self.k
            rate = self._rate[foot]
            rate[0] = -k * fx
            rate[1] = -k * fy
            rate[2] = -self.k_z * tz

    def patch_from_sole(self, foot: str) -> np.ndarray:
        """Return the rotation ``X = exp3(c * tau)`` with ``R_patch = R_sole X`` (3, 3), a view."""
        patch = self._patch[foot]
        if self._stale[foot]:
            w = self._work
            tx, ty = self._tilt[foot]
            w[0] = self._cx * tx
            w[1] = self._cy * ty
            patch[:] = pin.exp3(w)
            self._stale[foot] = False
        return patch

    def patch_se3(self, foot: str, out: pin.SE3 | None = None) -> pin.SE3:
        """Return the sole-to-patch placement X (``patch = sole * X``).

        A new SE3, or ``out`` overwritten (a caller's own, reused per update).
        """
        if out is None:
            return pin.SE3(self.patch_from_sole(foot), self._offset[foot].copy())
        out.rotation = self.patch_from_sole(foot)
        out.translation = self._offset[foot]
        return out

    def creep(self, foot: str) -> np.ndarray:
        """Return the patch's creep twist (linear [m/s], angular [rad/s], its frame) (6,).

        A view, valid until the next call for the same foot.
        """
        twist = self._creep[foot]
        twist[_CREEP_ROWS] = self._rate[foot]
        return twist
