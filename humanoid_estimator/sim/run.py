"""One scenario end to end: reference, joint plan, MuJoCo simulation, sensors, bag."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from humanoid_estimator.core.config import Config
from humanoid_estimator.core.errors import ConfigError
from humanoid_estimator.core.robot import RobotModel
from humanoid_estimator.sim.controller import SimLog, simulate
from humanoid_estimator.sim.model import SimModel, SimOptions
from humanoid_estimator.sim.record import START_TIME, write_bag
from humanoid_estimator.sim.scenarios import ScenarioOptions, build_reference
from humanoid_estimator.sim.sensors import Measured, SensorNoise, measure
from humanoid_estimator.sim.walking import JointPlan, solve_joint_plan


@dataclass
class ScenarioRun:
    """Everything one scenario produced.

    Attributes:
        plan: The joint plan (references and feedforward).
        log: The simulation log (ground truth).
        measured: The sensor readings.
        timing: Wall time of each stage {stage: seconds}.

    """

    plan: JointPlan
    log: SimLog
    measured: Measured
    timing: dict[str, float] = field(default_factory=dict)


def run_scenario(robot: RobotModel, scenario: str, options: ScenarioOptions | None = None,
                 sim_options: SimOptions | None = None, noise: SensorNoise | None = None,
                 seed: int = 1) -> ScenarioRun:
    """Plan, simulate and measure one scenario.

    Args:
        robot: The estimator's robot model (the simulated one applies ``sim_options``).
        scenario: 'stand', 'walk', 'turn' or 'sway'.
        options: Scenario options (defaults when None).
        sim_options: Physical options of the simulated robot (defaults when None).
        noise: Sensor model (defaults when None).
        seed: Seed of the sensor noise.

    Raises:
        ConfigError: Unknown scenario or an option out of range.
        ModelError: The model cannot be built or the IK fails.

    """
    options = options or ScenarioOptions()
    sim_options = sim_options or SimOptions()
    noise = noise or SensorNoise()
    timing = {}
    start = time.perf_counter()
    noise.validate()
    sim = SimModel(robot, sim_options)
    ref, q0 = build_reference(robot, scenario, options, sim_options.timestep)
    plan = solve_joint_plan(robot, ref, q0, mass_scale=sim_options.mass_scale)
    check_joint_limits(robot, plan.q, plan.dt)
    timing['plan'] = time.perf_counter() - start
    start = time.perf_counter()
    log = simulate(sim, plan)
    timing['simulate'] = time.perf_counter() - start
    start = time.perf_counter()
    measured = measure(log, noise, seed)
    timing['sensors'] = time.perf_counter() - start
    return ScenarioRun(plan, log, measured, timing)


def check_joint_limits(robot: RobotModel, q: np.ndarray, dt: float,
                       tolerance: float = 1.0e-3) -> None:
    """Raise ConfigError when planned joint positions leave the URDF limits.

    MuJoCo's copies of the limits are disabled (they would act silently), so the plan is
    checked here instead.

    Args:
        robot: Robot model (URDF position limits).
        q: Planned configurations (N, nq).
        dt: Sample period [s] (for the message).
        tolerance: Allowed excursion [rad].

    """
    model = robot.model
    joints = q[:, 7:]
    low, high = model.lowerPositionLimit[7:], model.upperPositionLimit[7:]
    excess = np.maximum(joints - high, low - joints)
    worst = np.unravel_index(np.argmax(excess), excess.shape)
    if excess[worst] > tolerance:
        k, j = worst
        raise ConfigError(f'the motion needs {robot.joint_names[j]} at {joints[k, j]:.3f} rad '
                          f'at t = {k * dt:.3f} s, beyond its limits [{low[j]:.3f}, '
                          f'{high[j]:.3f}]: reduce the step or motion amplitudes')


def record(run: ScenarioRun, path: str | Path, robot: RobotModel, config: Config,
           noise: SensorNoise, start_time: float = START_TIME,
           truth_rate: float = 1000.0, quantise_truth: bool = True) -> int:
    """Write a scenario run to a bag; return the message count (adds 'record' to timing)."""
    start = time.perf_counter()
    count = write_bag(path, robot, config, run.log, run.measured, noise, start_time, truth_rate,
                      quantise_truth)
    run.timing['record'] = time.perf_counter() - start
    return count
