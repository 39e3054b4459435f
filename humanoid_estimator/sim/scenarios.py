"""Scenarios: stand, walk, turn and sway, each a task-space reference starting at rest.

Every scenario starts and ends with the robot at rest in Talos' half-sitting posture, the soles'
mean at the world origin. ``walk`` and ``turn`` share one footstep generator (``turn`` is a walk
whose heading changes by the same amount at every step).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from humanoid_estimator.core.errors import ConfigError
from humanoid_estimator.core.robot import FEET, RobotModel
from humanoid_estimator.sim.walking import Reference, bump, half_sitting, lipm_com, min_jerk

SCENARIOS = ('stand', 'walk', 'turn', 'sway')
LEG_PREFIX = 'leg_'


@dataclass(frozen=True)
class ScenarioOptions:
    """Options of a scenario (each used by the scenarios it applies to).

    Attributes:
        steps: Number of steps (walk, turn); a closing step brings the feet side by side.
        step_length: Forward advance per step [m] (walk, turn).
        turn_angle: Total change of heading [rad] (turn; walk uses 0).
        single_support: Single-support duration [s].
        double_support: Double-support duration [s].
        step_height: Swing-foot clearance [m].
        rest_start: Time at rest at the start [s].
        rest_end: Time at rest at the end [s].
        duration: Duration of the motion between the rests [s] (stand, sway); the default
            makes them 10 s long.
        sway_amplitude: Lateral CoM sway amplitude [m] (sway).
        squat_depth: CoM lowering of each squat [m] (sway).
        arm_amplitude: Shoulder swing amplitude of the arm waving [rad] (sway).

    """

    steps: int = 8
    step_length: float = 0.15
    turn_angle: float = 0.0
    single_support: float = 0.9
    double_support: float = 0.3
    step_height: float = 0.05
    rest_start: float = 1.0
    rest_end: float = 0.5
    duration: float = 8.5
    sway_amplitude: float = 0.05
    squat_depth: float = 0.06
    arm_amplitude: float = 0.5

    def validate(self) -> None:
        """Raise ConfigError naming the first out-of-range option."""
        checks = [
            ('steps', 1 <= self.steps <= 100, 'between 1 and 100'),
            ('step_length', 0.0 <= self.step_length <= 0.3, 'between 0 and 0.3 m'),
            ('turn_angle', abs(self.turn_angle) <= np.pi, 'at most pi rad in magnitude'),
            ('single_support', 0.5 <= self.single_support <= 3.0, 'between 0.5 and 3 s'),
            ('double_support', 0.1 <= self.double_support <= 3.0, 'between 0.1 and 3 s'),
            ('step_height', 0.01 <= self.step_height <= 0.15, 'between 0.01 and 0.15 m'),
            ('rest_start', 1.0 <= self.rest_start <= 60.0, 'between 1 and 60 s'),
            ('rest_end', 0.0 <= self.rest_end <= 60.0, 'between 0 and 60 s'),
            ('duration', 0.5 <= self.duration <= 600.0, 'between 0.5 and 600 s'),
            ('sway_amplitude', 0.0 <= self.sway_amplitude <= 0.07, 'between 0 and 0.07 m'),
            ('squat_depth', 0.0 <= self.squat_depth <= 0.12, 'between 0 and 0.12 m'),
            ('arm_amplitude', 0.0 <= self.arm_amplitude <= 0.5, 'between 0 and 0.5 rad'),
        ]
        for name, ok, what in checks:
            if not ok:
                raise ConfigError(f'option {name}={getattr(self, name)!r} must be {what}')


def _yaw_se3(x: float, y: float, yaw: float) -> pin.SE3:
    c, s = np.cos(yaw), np.sin(yaw)
    return pin.SE3(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]),
                   np.array([x, y, 0.0]))


class _Start:
    """Initial posture and frames shared by all scenarios."""

    def __init__(self, robot: RobotModel):
        self.q0 = half_sitting(robot)
        data = robot.create_data()
        pin.framesForwardKinematics(robot.model, data, self.q0)
        self.com0 = pin.centerOfMass(robot.model, data, self.q0)
        self.feet0 = {f: data.oMf[robot.feet[f].frame_id].translation.copy() for f in FEET}
        self.posture_joints = [j for j in robot.joint_names if not j.startswith(LEG_PREFIX)]
        self.posture0 = {j: self.q0[7 + robot.joint_index[j]] for j in self.posture_joints}


def build_reference(robot: RobotModel, scenario: str, opts: ScenarioOptions,
                    dt: float) -> tuple[Reference, np.ndarray]:
    """Return the task-space reference of a scenario and the initial configuration.

    Args:
        robot: Robot model.
        scenario: One of SCENARIOS.
        opts: Scenario options.
        dt: Sample period [s].

    Raises:
        ConfigError: Unknown scenario or an option out of range.

    """
    if scenario not in SCENARIOS:
        raise ConfigError(f'unknown scenario {scenario!r}; choose one of {", ".join(SCENARIOS)}')
    opts.validate()
    start = _Start(robot)
    if scenario in ('walk', 'turn'):
        turn = opts.turn_angle if scenario == 'turn' else 0.0
        if scenario == 'turn' and turn == 0.0:
            turn = np.deg2rad(45.0)
        ref = _walk(robot, start, opts, turn, dt)
    else:
        ref = _in_place(robot, start, opts, dt, sway=scenario == 'sway')
    return ref, start.q0


def _in_place(robot: RobotModel, start: _Start, opts: ScenarioOptions, dt: float,
              sway: bool) -> Reference:
    n = int(round((opts.rest_start + opts.duration + opts.rest_end) / dt)) + 1
    t = np.arange(n) * dt
    tm = t - opts.rest_start
    active = (tm > 0.0) & (tm < opts.duration)
    # Smooth envelope: ramps in and out over 1 s (or a quarter of the motion if shorter).
    ramp = min(1.0, opts.duration / 4.0)
    env = np.where(active, min_jerk(tm / ramp) * min_jerk((opts.duration - tm) / ramp), 0.0)
    com = np.tile(start.com0, (n, 1))
    posture = {j: np.full(n, v) for j, v in start.posture0.items()}
    if sway:
        period = 4.0
        com[:, 1] += opts.sway_amplitude * env * np.sin(2.0 * np.pi * tm / period)
        com[:, 0] += 0.3 * opts.sway_amplitude * env * np.sin(4.0 * np.pi * tm / period)
        com[:, 2] -= opts.squat_depth * env * 0.5 * (1.0 - np.cos(2.0 * np.pi * tm / 2.5))
        phase = 2.0 * np.pi * tm / 1.6
        wave = opts.arm_amplitude * env * np.sin(phase)
        bend = opts.arm_amplitude * env * np.sin(0.5 * phase) ** 2
        for side, sign in (('left', 1.0), ('right', -1.0)):
            posture[f'arm_{side}_1_joint'] = posture[f'arm_{side}_1_joint'] + sign * 0.5 * wave
            posture[f'arm_{side}_4_joint'] = posture[f'arm_{side}_4_joint'] - 0.5 * bend
            posture[f'arm_{side}_2_joint'] = posture[f'arm_{side}_2_joint'] + sign * 0.3 * (
                opts.arm_amplitude * env)
        posture['head_1_joint'] = posture['head_1_joint'] + 0.2 * env * np.sin(
            2.0 * np.pi * tm / 3.0)
        posture['torso_1_joint'] = posture['torso_1_joint'] + 0.15 * env * np.sin(
            2.0 * np.pi * tm / 5.0)
    zmp = _zmp_of(com, robot.gravity, dt)
    feet = {f: [_yaw_se3(start.feet0[f][0], start.feet0[f][1], 0.0)] * n for f in FEET}
    support = _split(zmp, start.feet0['left'][:2], start.feet0['right'][:2])
    return Reference(dt, com, zmp, feet, np.zeros(n), posture, support,
                     {f: np.zeros(n, dtype=bool) for f in FEET})


def _zmp_of(com: np.ndarray, gravity: float, dt: float) -> np.ndarray:
    """Return the LIPM ZMP of a CoM path (varying height): p = c - c_z c''_xy / (g + c''_z)."""
    acc = np.zeros_like(com)
    acc[1:-1] = (com[2:] - 2.0 * com[1:-1] + com[:-2]) / dt ** 2
    return com[:, :2] - (com[:, 2:3] / (gravity + acc[:, 2:3])) * acc[:, :2]


def _split(zmp: np.ndarray, left: np.ndarray, right: np.ndarray) -> dict[str, np.ndarray]:
    """Return the left/right support fractions from the ZMP's position between two feet."""
    axis = left - right
    alpha = np.clip((zmp - right) @ axis / (axis @ axis), 0.0, 1.0)
    return {'left': alpha, 'right': 1.0 - alpha}


def _walk(robot: RobotModel, start: _Start, opts: ScenarioOptions, turn: float,
          dt: float) -> Reference:
    half_width = 0.5 * (start.feet0['left'][1] - start.feet0['right'][1])
    offsets = {'left': half_width, 'right': -half_width}
    # Walking centre after each step: advance step_length along the heading, then turn.
    dyaw = turn / opts.steps
    centres = [(0.0, 0.0, 0.0)]
    for _ in range(opts.steps):
        x, y, yaw = centres[-1]
        heading = yaw + 0.5 * dyaw
        centres.append((x + opts.step_length * np.cos(heading),
                        y + opts.step_length * np.sin(heading), yaw + dyaw))

    def foot_at(foot: str, centre: tuple[float, float, float]) -> pin.SE3:
        x, y, yaw = centre
        off = offsets[foot]
        return _yaw_se3(x - off * np.sin(yaw), y + off * np.cos(yaw), yaw)

    # Steps: the right foot first; step j lands on centre j; a closing step lands the other
    # foot on the last centre.
    swings = []
    for j in range(1, opts.steps + 1):
        swings.append(('right' if j % 2 == 1 else 'left', j))
    swings.append(('left' if opts.steps % 2 == 1 else 'right', opts.steps))
    lead = 0.6   # [s] between the end of the rest and the first weight shift (and after the last)
    t_ds, t_ss = opts.double_support, opts.single_support
    t_first = opts.rest_start + lead
    t_motion_end = t_first + len(swings) * (t_ds + t_ss) + t_ds
    total = t_motion_end + lead + opts.rest_end
    n = int(round(total / dt)) + 1
    t = np.arange(n) * dt

    placements = {f: foot_at(f, centres[0]) for f in FEET}
    feet = {f: np.empty(n, dtype=object) for f in FEET}
    swing_mask = {f: np.zeros(n, dtype=bool) for f in FEET}
    support = {f: np.full(n, 0.5) for f in FEET}
    zmp = np.zeros((n, 2))
    for f in FEET:
        for k in range(n):
            feet[f][k] = placements[f]

    def mid(a: pin.SE3, b: pin.SE3) -> np.ndarray:
        return 0.5 * (a.translation[:2] + b.translation[:2])

    zmp_prev = mid(placements['left'], placements['right'])
    zmp[:] = zmp_prev
    t0 = t_first
    for foot, j in swings:
        stance = 'left' if foot == 'right' else 'right'
        p_stance = placements[stance].translation[:2]
        # Double support: the ZMP and the weight move onto the stance foot.
        ds = (t >= t0) & (t < t0 + t_ds)
        s = (t[ds] - t0) / t_ds
        zmp[ds] = zmp_prev + np.outer(s, p_stance - zmp_prev)
        ss_start = t0 + t_ds
        ss = (t >= ss_start) & (t < ss_start + t_ss)
        zmp[ss] = p_stance
        # Support fractions: the ZMP's position between the feet (the swing foot unloaded).
        after = t >= t0
        split = _split(zmp[after], placements['left'].translation[:2],
                       placements['right'].translation[:2])
        for f in FEET:
            support[f][after] = split[f]
        support[foot][ss] = 0.0
        support[stance][ss] = 1.0
        # Swing foot: minimum jerk in x, y, yaw; a bump in z.
        src, dst = placements[foot], foot_at(foot, centres[j])
        s = (t[ss] - ss_start) / t_ss
        blend = min_jerk(s)
        yaw_src = np.arctan2(src.rotation[1, 0], src.rotation[0, 0])
        yaw_dst = np.arctan2(dst.rotation[1, 0], dst.rotation[0, 0])
        xy = src.translation[:2] + np.outer(blend, dst.translation[:2] - src.translation[:2])
        yaw = yaw_src + blend * (yaw_dst - yaw_src)
        z = opts.step_height * bump(s)
        idx = np.flatnonzero(ss)
        for i, k in enumerate(idx):
            m = _yaw_se3(xy[i, 0], xy[i, 1], yaw[i])
            m.translation[2] = z[i]
            feet[foot][k] = m
        swing_mask[foot][ss] = True
        for k in np.flatnonzero(t >= ss_start + t_ss):
            feet[foot][k] = dst
        placements[foot] = dst
        zmp[t >= ss_start + t_ss] = p_stance
        zmp_prev = p_stance
        t0 = ss_start + t_ss
    # Final double support: the ZMP returns between the feet.
    final = mid(placements['left'], placements['right'])
    ds = (t >= t0) & (t < t0 + t_ds)
    s = (t[ds] - t0) / t_ds
    zmp[ds] = zmp_prev + np.outer(s, final - zmp_prev)
    zmp[t >= t0 + t_ds] = final
    after = t >= t0
    split = _split(zmp[after], placements['left'].translation[:2],
                   placements['right'].translation[:2])
    for f in FEET:
        support[f][after] = split[f]

    rest_start = int(round(opts.rest_start / dt))
    offset = start.com0[:2] - mid(foot_at('left', centres[0]), foot_at('right', centres[0]))
    com_xy = lipm_com(zmp, start.com0[2], robot.gravity, dt, start.com0[:2] - offset,
                      rest_start, max(int(round(opts.rest_end / dt)), 1))
    com = np.empty((n, 3))
    # The CoM of half-sitting is slightly off the soles' centre: keep that offset in the
    # heading frame (it is part of the posture, and the ZMP follows it).
    yaw_l = np.array([np.arctan2(m.rotation[1, 0], m.rotation[0, 0]) for m in feet['left']])
    yaw_r = np.array([np.arctan2(m.rotation[1, 0], m.rotation[0, 0]) for m in feet['right']])
    heading = 0.5 * (yaw_l + yaw_r)
    c, s_ = np.cos(heading), np.sin(heading)
    com[:, 0] = com_xy[:, 0] + c * offset[0] - s_ * offset[1]
    com[:, 1] = com_xy[:, 1] + s_ * offset[0] + c * offset[1]
    com[:, 2] = start.com0[2]
    zmp_out = zmp + np.stack([c * offset[0] - s_ * offset[1], s_ * offset[0] + c * offset[1]],
                             axis=1)
    posture = {j: np.full(n, v) for j, v in start.posture0.items()}
    return Reference(dt, com, zmp_out, {f: list(feet[f]) for f in FEET}, heading, posture,
                     support, swing_mask)
