"""The interface every estimator implements, and the factory that builds one by name."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from humanoid_estimator.core.config import Config
from humanoid_estimator.core.measurements import (
    BaseState,
    ImuSample,
    JointSample,
    UpdateInfo,
    WrenchSample,
)
from humanoid_estimator.core.robot import RobotModel


@dataclass
class EstimatorStats:
    """Counters and the last update of each measurement group.

    Attributes:
        accepted: Accepted updates per group.
        rejected: Updates rejected by the chi-square gate (or a non-positive-definite S).
        isolated: Rows dropped per group from updates that were applied without them: the
            encoder channels whose own NIS failed the gate when their group's did (dynamics).
        last: Last update per group (innovation, S, NIS).
        contacts: Current contact state per foot.
        events: Notable events (contact changes, re-initialisations) as (t, text).

    """

    accepted: Counter[str] = field(default_factory=Counter)
    rejected: Counter[str] = field(default_factory=Counter)
    isolated: Counter[str] = field(default_factory=Counter)
    last: dict[str, UpdateInfo] = field(default_factory=dict)
    contacts: dict[str, bool] = field(default_factory=dict)
    events: list[tuple[float, str]] = field(default_factory=list)

    def record(self, info: UpdateInfo) -> None:
        """Count one update and keep it as the group's last."""
        (self.accepted if info.accepted else self.rejected)[info.group] += 1
        self.last[info.group] = info


class DeferredStats(EstimatorStats):
    """EstimatorStats whose ``last`` entries of the latest batched update are built when read.

    An estimator that updates several groups per tick hands ``defer_last`` what builds their
    UpdateInfo instead of building them: a tick whose diagnostics nobody reads (most of them)
    skips that work. Reading ``last`` (``record`` included) builds the pending entries first,
    so it holds the same values, in the same key order, as when they are written at once.
    """

    _pending: tuple[tuple[str, ...], Callable[..., Iterable[UpdateInfo]], tuple] | None = None

    @property  # type: ignore[override]
    def last(self) -> dict[str, UpdateInfo]:
        """Return the last update per group (innovation, S, NIS), pending ones built."""
        if self._pending is not None:
            self._flush()
        return self._last

    @last.setter
    def last(self, value: dict[str, UpdateInfo]) -> None:
        self._last = value
        self._pending = None

    def defer_last(self, groups: tuple[str, ...], build: Callable[..., Iterable[UpdateInfo]],
                   args: tuple[Any, ...]) -> None:
        """Make ``build(*args)`` (the UpdateInfo of ``groups``, in order) the pending entries.

        The arguments must stay unchanged until the entries are built (e.g. fresh arrays per
        tick). A pending batch of other groups is built first, which keeps the key order of
        groups first seen there and the entries that this batch does not replace.
        """
        pending = self._pending
        if pending is not None and pending[0] != groups:
            self._flush()
        self._pending = (groups, build, args)

    def _flush(self) -> None:
        _, build, args = self._pending
        self._pending = None
        last = self._last
        for info in build(*args):
            last[info.group] = info


class Estimator(ABC):
    """A floating-base estimator fed with time-ordered samples.

    The caller (``Pipeline``) guarantees strictly increasing IMU stamps and hands joint and
    wrench samples in stamp order; each is applied at the filter's current time, which is the
    stamp of the last IMU sample. ``estimate()`` is None until the filter has initialised.

    Args:
        robot: The robot model.
        config: The estimator config.

    """

    name = 'base'
    # True for an estimator whose model needs measured joint torques (JointState.effort).
    requires_torques = False

    def __init__(self, robot: RobotModel, config: Config):
        self.robot = robot
        self.config = config
        self.stats = EstimatorStats()

    @abstractmethod
    def process_imu(self, imu: ImuSample) -> None:
        """Propagate the state to ``imu.t`` (and apply IMU corrections, if the model has any)."""

    @abstractmethod
    def process_joints(self, joints: JointSample) -> None:
        """Apply encoder readings (kinematic and joint updates) at the current time."""

    @abstractmethod
    def process_wrench(self, wrench: WrenchSample) -> None:
        """Apply a foot wrench (contact detection; inputs of the dynamics model)."""

    @abstractmethod
    def estimate(self) -> BaseState | None:
        """Return the current base estimate, or None before initialisation."""

    @abstractmethod
    def reset(self) -> None:
        """Forget the state; the filter re-initialises from the next samples at rest."""


def make_estimator(name: str, robot: RobotModel, config: Config) -> Estimator:
    """Build the estimator called ``name`` ('ins' or 'dynamics').

    Raises:
        ValueError: Unknown name.

    """
    if name == 'ins':
        from humanoid_estimator.core.ins import InsEstimator
        return InsEstimator(robot, config)
    if name == 'dynamics':
        from humanoid_estimator.core.dynamics import DynamicsEstimator
        return DynamicsEstimator(robot, config)
    raise ValueError(f'unknown estimator {name!r}: expected ins or dynamics')
