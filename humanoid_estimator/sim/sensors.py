"""Sensor model applied after the simulation: seeded noise, biases and quantisation.

The figures describe the simulated hardware, so they are fixed here rather than read from the
estimator's config (whose tuning may change without changing the sample bags); they equal the
config's defaults of ``imu.*``, ``joints.*`` and ``feet.*`` noise when this was written. IMU
densities become discrete sigmas at the sample rate: sigma = density * sqrt(rate). At 1 kHz:

    gyro:  2.0e-3 rad/s/sqrt(Hz) -> 0.063 rad/s; bias N(0, 0.01 rad/s), walk 1e-5 rad/s^2/sqrt(Hz)
    accel: 2.0e-2 m/s^2/sqrt(Hz) -> 0.63 m/s^2; bias N(0, 0.1 m/s^2), walk 1e-4 m/s^3/sqrt(Hz)
    joints: position 5e-5 rad then a 17-bit encoder (2 pi / 2^17 = 4.8e-5 rad), velocity
            5e-3 rad/s, torque 0.5 N m;  feet: force 5 N, torque 0.5 N m.

Values are rounded to a realistic output resolution (16-bit IMU words: 2^-12 rad/s, 2^-8 m/s^2;
joint velocities 2^-8 rad/s, torques 2^-3 N m; forces 2^-4 N, torques 2^-8 N m), each well
below its noise: power-of-two steps keep the float64 values exact and short,
which also lets the bags compress. Each sensor draws from its own stream spawned from the seed,
so changing one figure leaves the others' noise unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from humanoid_estimator.core.errors import ConfigError
from humanoid_estimator.core.robot import FEET
from humanoid_estimator.sim.controller import SimLog

ENCODER_BITS = 17


@dataclass(frozen=True)
class SensorNoise:
    """Every figure of the sensor model (0 disables a term).

    Attributes:
        gyro_noise: Gyro white-noise density [rad/s/sqrt(Hz)].
        gyro_bias: Standard deviation of the constant gyro bias drawn per axis [rad/s].
        gyro_bias_walk: Gyro bias random walk [rad/s^2/sqrt(Hz)].
        accel_noise: Accelerometer white-noise density [m/s^2/sqrt(Hz)].
        accel_bias: Standard deviation of the constant accelerometer bias per axis [m/s^2].
        accel_bias_walk: Accelerometer bias random walk [m/s^3/sqrt(Hz)].
        joint_position: Joint position white noise before encoder quantisation [rad].
        encoder_bits: Encoder resolution [bits per turn]; 0 disables quantisation.
        joint_velocity: Joint velocity white noise [rad/s].
        joint_torque: Joint torque white noise [N m].
        force: Foot force white noise per axis [N].
        torque: Foot torque white noise per axis [N m].
        quantise: Round IMU, velocity, torque and wrench values to their output resolution.

    """

    gyro_noise: float = 2.0e-3
    gyro_bias: float = 1.0e-2
    gyro_bias_walk: float = 1.0e-5
    accel_noise: float = 2.0e-2
    accel_bias: float = 1.0e-1
    accel_bias_walk: float = 1.0e-4
    joint_position: float = 5.0e-5
    encoder_bits: int = ENCODER_BITS
    joint_velocity: float = 5.0e-3
    joint_torque: float = 0.5
    force: float = 5.0
    torque: float = 0.5
    quantise: bool = True

    def validate(self) -> None:
        """Raise ConfigError naming the first negative or non-finite figure."""
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool):
                continue
            if not np.isfinite(value) or value < 0:
                raise ConfigError(f'sensor noise {f.name}={value!r} must be finite and >= 0')
        if self.encoder_bits > 32:
            raise ConfigError(f'sensor noise encoder_bits={self.encoder_bits} must be <= 32')

    @classmethod
    def off(cls) -> SensorNoise:
        """Return a model without noise, bias or quantisation (the simulator's values)."""
        return cls(**{f.name: (False if f.type in ('bool', bool) else 0)
                      for f in fields(cls)})


# Output resolution of each value [unit of the value].
RESOLUTION = {
    'gyro': 2.0 ** -12, 'accel': 2.0 ** -8, 'velocity': 2.0 ** -8, 'torque': 2.0 ** -3,
    'force': 2.0 ** -4, 'moment': 2.0 ** -8,
}


@dataclass
class Measured:
    """Sensor readings at the tick rate (arrays as in SimLog) and the true IMU biases.

    Attributes:
        joint_position: (N, nj) [rad].
        joint_velocity: (N, nj) [rad/s].
        joint_torque: (N, nj) [N m].
        gyro: (N, 3) [rad/s, IMU frame].
        accel: (N, 3) [m/s^2, IMU frame].
        wrench: {foot: (N, 6)} ground-on-sole (force, torque) in the sole frame.
        gyro_bias: True gyro bias (N, 3) [rad/s].
        accel_bias: True accelerometer bias (N, 3) [m/s^2].

    """

    joint_position: np.ndarray
    joint_velocity: np.ndarray
    joint_torque: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    wrench: dict[str, np.ndarray]
    gyro_bias: np.ndarray
    accel_bias: np.ndarray


def _round(x: np.ndarray, step: float, enabled: bool) -> np.ndarray:
    return np.round(x / step) * step if enabled and step > 0 else x


def measure(log: SimLog, noise: SensorNoise, seed: int) -> Measured:
    """Return the sensor readings of a simulation log.

    Args:
        log: The simulation log (true values).
        noise: The sensor model.
        seed: Seed of the random streams.

    Returns:
        The measured values and the true biases.

    Raises:
        ConfigError: A negative or non-finite figure.

    """
    noise.validate()
    n, dt = log.n, log.dt
    rate = 1.0 / dt
    streams = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(8)]

    def imu_bias(rng: np.random.Generator, const: float, walk: float) -> np.ndarray:
        b0 = const * rng.standard_normal(3)
        steps = walk * np.sqrt(dt) * rng.standard_normal((n, 3))
        steps[0] = 0.0
        return b0 + np.cumsum(steps, axis=0)

    gyro_bias = imu_bias(streams[0], noise.gyro_bias, noise.gyro_bias_walk)
    accel_bias = imu_bias(streams[1], noise.accel_bias, noise.accel_bias_walk)
    gyro = log.gyro + gyro_bias + noise.gyro_noise * np.sqrt(rate) * streams[2].standard_normal(
        (n, 3))
    accel = log.accel + accel_bias + noise.accel_noise * np.sqrt(rate) * (
        streams[3].standard_normal((n, 3)))
    nj = log.q.shape[1] - 7
    pos = log.q[:, 7:] + noise.joint_position * streams[4].standard_normal((n, nj))
    if noise.encoder_bits > 0:
        pos = _round(pos, 2.0 * np.pi / 2.0 ** noise.encoder_bits, True)
    vel = log.v[:, 6:] + noise.joint_velocity * streams[5].standard_normal((n, nj))
    tau = log.tau + noise.joint_torque * streams[6].standard_normal((n, nj))
    wrench = {}
    rng = streams[7]
    for foot in FEET:
        w = log.wrench[foot].copy()
        w[:, :3] += noise.force * rng.standard_normal((n, 3))
        w[:, 3:] += noise.torque * rng.standard_normal((n, 3))
        w[:, :3] = _round(w[:, :3], RESOLUTION['force'], noise.quantise)
        w[:, 3:] = _round(w[:, 3:], RESOLUTION['moment'], noise.quantise)
        wrench[foot] = w
    q = noise.quantise
    return Measured(pos, _round(vel, RESOLUTION['velocity'], q),
                    _round(tau, RESOLUTION['torque'], q), _round(gyro, RESOLUTION['gyro'], q),
                    _round(accel, RESOLUTION['accel'], q), wrench, gyro_bias, accel_bias)
