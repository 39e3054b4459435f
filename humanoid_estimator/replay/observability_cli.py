"""``humanoid-estimator observability``: rank analysis of the linearised dynamics EKF.

    humanoid-estimator observability --config config/toro_like.yaml
    humanoid-estimator observability --config config/talos.yaml --state from-bag bags/walk --at 3
    humanoid-estimator observability --config config/toro_like.yaml --no-bias --no-accel-bias

Linearises the dynamics EKF at a state (standing still on both feet, or the filter's estimate at
time T of a bag, its base wrench bias included), then prints for every subset of measurement
groups the rank of the observability matrix against the state dimension, the named
unobservable directions, how many base-wrench-bias and accelerometer-bias directions are
observable (each unobservable one with the state motion that compensates it) and the
singular-value gap of the rank decisions, for both treatments of the stance-foot anchors
(see core/observability.py). The state carries the base wrench bias when the config's
``dynamics.base_wrench_bias`` is set, unless ``--bias`` / ``--no-bias`` says otherwise, and
the accelerometer bias when ``dynamics.accel_bias`` is, unless ``--accel-bias`` /
``--no-accel-bias`` says otherwise; the filter's layout: x, wrench bias, accelerometer bias,
anchors.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from humanoid_estimator.core import observability as obs
from humanoid_estimator.core.config import Config, load_config
from humanoid_estimator.core.dynamics import DynamicsEstimator, DynamicsModel
from humanoid_estimator.core.errors import ConfigError
from humanoid_estimator.core.robot import FEET, RobotModel


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the subcommand's options."""
    parser.add_argument('--config', required=True, type=Path, help='estimator config (YAML)')
    parser.add_argument('--state', nargs='+', default=['standing'], metavar='STATE',
                        help='"standing" (default: still, both feet down, static torques) or '
                             '"from-bag BAG" (the dynamics estimate at --at)')
    parser.add_argument('--at', type=float, default=None,
                        help='bag time [s from the first IMU sample] for --state from-bag')
    parser.add_argument('--anchors', choices=('estimated', 'known', 'both'), default='both',
                        help='foot anchors as estimated states (the filter) or known constants')
    parser.add_argument('--dt', type=float, default=1e-3, help='step of the discrete system [s]')
    parser.add_argument('--method', choices=('ltv', 'lti'), default='ltv',
                        help='ltv: stacked C_k Phi_k along the model trajectory over --window '
                             '(sound at moving states); lti: invariant-subspace test of one '
                             'linearisation (exact at rest)')
    parser.add_argument('--window', type=float, default=0.1,
                        help='length of the ltv window [s]')
    parser.add_argument('--tol', type=float, default=1e-9,
                        help='relative singular-value threshold of the rank decisions')
    parser.add_argument('--bias', action=argparse.BooleanOptionalAction, default=None,
                        help='carry the base wrench bias (6 states after x) as the filter does; '
                             'default: the config\'s dynamics.base_wrench_bias')
    parser.add_argument('--accel-bias', action=argparse.BooleanOptionalAction, default=None,
                        help='carry the accelerometer bias (3 states after the wrench bias) as '
                             'the filter does; default: the config\'s dynamics.accel_bias')
    parser.add_argument('--json', type=Path, default=None, help='also write the table as JSON')


class _Snapshot(DynamicsEstimator):
    """A dynamics estimator that keeps its state at the first estimate at or after ``at``."""

    def __init__(self, robot: RobotModel, config: Config, at: float):
        super().__init__(robot, config)
        self.at = at
        self.t_first: float | None = None
        self.snapshot: tuple | None = None

    def process_imu(self, imu):  # noqa: D102 (same as the base class)
        if self.t_first is None:
            self.t_first = imu.t
        super().process_imu(imu)

    def estimate(self):  # noqa: D102
        state = super().estimate()
        if (state is not None and self.snapshot is None and self.t_first is not None
                and self.t - self.t_first >= self.at):
            stance = tuple(f for f in FEET if self.contacts.in_contact(f))
            # self.bias: the wrench bias (nw), then the accelerometer's (nb - nw).
            bias, accel = np.zeros(6), np.zeros(3)
            bias[:self.nw] = self.bias[:self.nw]
            accel[:self.nb - self.nw] = self.bias[self.nw:self.nb]
            self.snapshot = (self.q.copy(), self.v.copy(), self.tau.copy(),
                             {f: w.copy() for f, w in self.wrenches.items()}, stance, bias,
                             accel, self.t)
        return state


def _state(args: argparse.Namespace, robot: RobotModel, config: Config, dyn: DynamicsModel):
    kind = args.state[0]
    if kind == 'standing' and len(args.state) == 1:
        return (*obs.standing_state(robot, dyn), np.zeros(6), np.zeros(3),
                'standing still on both feet')
    if kind == 'from-bag' and len(args.state) == 2:
        if args.at is None:
            raise ConfigError('--state from-bag needs --at T')
        from humanoid_estimator.replay.run import run_bag
        est = _Snapshot(robot, config, args.at)
        run_bag(args.state[1], config, est)
        if est.snapshot is None:
            raise ConfigError(f'the bag ends before --at {args.at} s (or the filter never '
                              'initialised)')
        q, v, tau, w, stance, bias, accel, t = est.snapshot
        return q, v, tau, w, stance, bias, accel, f'{args.state[1]} at t = {t:.3f} s'
    raise ConfigError(f'--state: expected "standing" or "from-bag BAG", got {args.state}')


def run(args: argparse.Namespace) -> int:
    """Print the observability table; return 0."""
    config = load_config(args.config)
    robot = RobotModel(config)
    dyn = DynamicsModel(robot)
    q, v, tau, wrenches, stance, bias_value, accel_value, where = _state(args, robot, config,
                                                                        dyn)
    bias = bool(config['dynamics.base_wrench_bias']) if args.bias is None else args.bias
    accel_bias = (bool(config['dynamics.accel_bias']) if args.accel_bias is None
                  else args.accel_bias)
    modes = ('estimated', 'known') if args.anchors == 'both' else (args.anchors,)
    report = {'config': str(args.config), 'state': where, 'method': args.method,
              'nq': robot.nq, 'nv': robot.nv, 'x_dim': 2 * robot.nv, 'bias': bias,
              'bias_value': bias_value.tolist(), 'accel_bias': accel_bias,
              'accel_bias_value': accel_value.tolist(), 'stance': list(stance), 'tables': {}}
    print(f'{args.config}: nq = {robot.nq}, nv = {robot.nv}, x in R^{2 * robot.nv}'
          + (' + base wrench bias b in R^6' if bias else '')
          + (' + accelerometer bias b_a in R^3' if accel_bias else '')
          + f'; linearised at: {where}; stance: {", ".join(stance) or "none"}; '
          f'dt = {args.dt} s; '
          + (f'time-varying test over {args.window} s' if args.method == 'ltv'
             else 'time-invariant test'))
    if np.any(bias_value):
        print('bias at the linearisation point [N, N m, root frame]: '
              + ' '.join(f'{b:+.2f}' for b in bias_value))
    if np.any(accel_value):
        # Not a linearisation input: the measurement is affine in b_a.
        print('accelerometer bias of the filter there [m/s^2, IMU frame]: '
              + ' '.join(f'{b:+.3f}' for b in accel_value))
    print('groups: qj joint positions, vj joint velocities, gyro, acc accelerometer, '
          'fvel foot velocity, fpose foot pose'
          + ('; wrench: observable base-wrench-bias directions of 6' if bias else '')
          + ('; acc-b: observable accelerometer-bias directions of 3' if accel_bias else ''))
    for mode in modes:
        if args.method == 'ltv':
            steps = max(2, round(args.window / args.dt))
            system = obs.trajectory_system(dyn, q, v, tau, wrenches, stance, config, args.dt,
                                           steps, mode, bias=bias, base_wrench=bias_value,
                                           accel_bias=accel_bias)
        else:
            system = obs.linear_system(dyn, q, v, tau, wrenches, stance, config, args.dt, mode,
                                       bias=bias, base_wrench=bias_value,
                                       accel_bias=accel_bias)
        coords = obs.coordinate_names(robot, system.anchors, system.n_b, system.n_ab)
        results = obs.table(system, coords, tol=args.tol)
        n_anchor = system.n - system.n_x - system.n_b - system.n_ab
        print()
        print(f'anchors {mode}: state dimension {system.n} (x: {system.n_x}'
              + (f', wrench bias: {system.n_b}' if system.n_b else '')
              + (f', accelerometer bias: {system.n_ab}' if system.n_ab else '')
              + (f', anchors: {n_anchor})' if n_anchor else ')'))
        print(f'{"groups":<34} {"rank":>9}  {"gap (kept/dropped)":>19}'
              + ('  wrench' if system.n_b else '') + ('  acc-b' if system.n_ab else '')
              + '  unobservable')
        rows = []
        for res in results:
            label = '+'.join(obs.SHORT[g] for g in res.groups)
            text = obs.compress(res.unobservable)
            if res.bias_directions:
                text += '; wrench bias unobservable: ' + ' | '.join(res.bias_directions)
            if res.accel_bias_directions:
                text += ('; accelerometer bias unobservable: '
                         + ' | '.join(res.accel_bias_directions))
            if res.other:
                text += f'; {res.other} other: ' + ' | '.join(res.other_description)
            seen = (f'  {system.n_b - res.bias_unobservable:>4}/{system.n_b}' if system.n_b
                    else '')
            if system.n_ab:
                seen += f'  {system.n_ab - res.accel_bias_unobservable:>3}/{system.n_ab}'
            print(f'{label:<34} {res.rank:>4}/{res.n:<4}  {res.gap[0]:9.1e}/{res.gap[1]:<9.1e}'
                  f'{seen}  {text}')
            rows.append({'groups': list(res.groups), 'rank': res.rank, 'n': res.n,
                         'unobservable': res.unobservable, 'other': res.other,
                         'other_description': res.other_description,
                         'bias_unobservable': res.bias_unobservable,
                         'bias_unobservable_directions': res.bias_directions,
                         'accel_bias_unobservable': res.accel_bias_unobservable,
                         'accel_bias_unobservable_directions': res.accel_bias_directions,
                         'gap_kept': res.gap[0], 'gap_dropped': res.gap[1]})
        full = results[-1]
        print(f'all groups: rank {full.rank} of {full.n}'
              + (' (full rank)' if full.rank == full.n else
                 f'; unobservable: {obs.compress(full.unobservable)}'))
        report['tables'][mode] = rows
    if args.json is not None:
        args.json.write_text(json.dumps(report, indent=1, default=_jsonable))
    return 0


def _jsonable(value):
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(type(value))
