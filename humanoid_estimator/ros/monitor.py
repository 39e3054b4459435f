"""Input-stream supervision for the node: rates, silence, missing topics, and filter health.

Pure Python (no rclpy) so the rules can be tested without middleware. Times passed in are the
node's monotonic receipt times [s]; stamps are the messages' header stamps [s].

States of a stream:
- ``waiting``: no message yet, and no stream has delivered for long enough to judge.
- ``ok``: messages arrive.
- ``missing``: never delivered although other streams have delivered for ``timeout``; a missing
  foot is a warning (the node runs without it), a missing IMU or JointState an error.
- ``stopped``: delivered, then silent for longer than ``timeout``: an error, until it returns.

Health of the filter (diagnostic level): ERROR when a stream stopped, the IMU or the joints are
missing, or the IMU flows but no estimate came out in the last period after the first; WARN when
a foot is missing, inputs are awaited, the filter is initialising or was reset, or messages were
rejected, late or duplicated in the period; OK otherwise.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

from humanoid_estimator.core.pipeline import STREAMS

OK, WARN, ERROR = 0, 1, 2
LEVEL_NAMES = {OK: 'OK', WARN: 'WARN', ERROR: 'ERROR'}
REQUIRED = ('imu', 'joints')


@dataclass
class StreamState:
    """What is known of one input stream.

    Attributes:
        status: 'waiting', 'ok', 'missing' or 'stopped'.
        last_receipt: Monotonic time of the last message [s], or None.
        count: Messages received in the current period.
        first_stamp: Header stamp of the period's first message [s].
        last_stamp: Header stamp of the period's last message [s].

    """

    status: str = 'waiting'
    last_receipt: float | None = None
    count: int = 0
    first_stamp: float = float('nan')
    last_stamp: float = float('nan')

    def rate(self) -> float:
        """Return the stream's rate over the period from its header stamps [Hz] (0 if < 2)."""
        span = self.last_stamp - self.first_stamp
        if self.count < 2 or not span > 0.0:
            return 0.0
        return (self.count - 1) / span


@dataclass
class TickTimes:
    """Wall time spent in the estimator per emitted estimate, over one period [s]."""

    count: int = 0
    total: float = 0.0
    worst: float = 0.0

    def add(self, seconds: float, ticks: int) -> None:
        """Account ``seconds`` spent producing ``ticks`` estimates."""
        self.count += ticks
        self.total += seconds
        self.worst = max(self.worst, seconds / ticks)

    def mean(self) -> float:
        """Return the mean time per estimate [s] (0 when none)."""
        return self.total / self.count if self.count else 0.0


@dataclass
class StreamMonitor:
    """Track every input stream and tell which ones the pipeline should wait for.

    Args:
        timeout: Silence after which a stream counts as stopped, and delay after the first
            message of any stream after which a silent stream counts as missing [s].
        streams: Stream names.

    """

    timeout: float
    streams: tuple[str, ...] = STREAMS
    states: dict[str, StreamState] = field(default_factory=dict)
    first_receipt: float | None = None

    def __post_init__(self) -> None:
        self.states = {s: StreamState() for s in self.streams}

    def seen(self, stream: str, now: float, stamp: float) -> str | None:
        """Record a message of ``stream`` received at ``now`` with header ``stamp``.

        Returns:
            A note when the stream returns after being stopped or missing, else None.

        """
        st = self.states[stream]
        note = None
        if st.status in ('stopped', 'missing'):
            note = f'{stream} input resumed'
        st.status = 'ok'
        st.last_receipt = now
        if self.first_receipt is None:
            self.first_receipt = now
        if st.count == 0:
            st.first_stamp = stamp
        st.count += 1
        st.last_stamp = stamp
        return note

    def update(self, now: float) -> list[tuple[int, str, str]]:
        """Re-evaluate silence at ``now``; return (level, stream, text) of each state change."""
        events = []
        for name, st in self.states.items():
            if st.last_receipt is None:
                if (st.status == 'waiting' and self.first_receipt is not None
                        and now - self.first_receipt > self.timeout):
                    st.status = 'missing'
                    level = ERROR if name in REQUIRED else WARN
                    events.append((level, name, f'no {name} message {self.timeout:g} s after '
                                   'the first input'))
            elif st.status == 'ok' and now - st.last_receipt > self.timeout:
                st.status = 'stopped'
                events.append((ERROR, name, f'{name} input stopped: no message for '
                               f'{now - st.last_receipt:.2f} s'))
        return events

    def active(self) -> tuple[str, ...]:
        """Return the streams the pipeline should wait for (delivering or not yet judged)."""
        act = tuple(s for s, st in self.states.items() if st.status in ('ok', 'waiting'))
        return act if 'imu' in act else ('imu', *act)

    def start_period(self) -> None:
        """Reset the per-period counts (after a diagnostics publication)."""
        for st in self.states.values():
            st.count = 0
            st.first_stamp = st.last_stamp = float('nan')


@dataclass
class PeriodCounts:
    """Pipeline counters at the start of a diagnostics period, to report what changed in it."""

    outputs: int = 0
    resets: int = 0
    late: int = 0
    duplicate: int = 0
    rejected: int = 0
    nonfinite: int = 0
    future: int = 0
    divergences: int = 0


def assess(monitor: StreamMonitor, *, outputs: int, had_output: bool, resets: int,
           problems: Counter[str]) -> tuple[int, str]:
    """Return the (level, message) of the filter over the last period.

    Args:
        monitor: The stream monitor (after ``update``).
        outputs: Estimates emitted in the period.
        had_output: Whether any estimate was ever emitted.
        resets: Filter resets in the period.
        problems: Counts in the period of 'rejected', 'late', 'duplicate', 'future',
            'nonfinite', 'divergence'; 'waiting' is 1 while the filter waits for rest to
            re-initialise after a divergence (core.health).

    """
    states = monitor.states
    errors, warnings = [], []
    for name, st in states.items():
        if st.status == 'stopped':
            errors.append(f'{name} stopped')
        elif st.status == 'missing':
            (errors if name in REQUIRED else warnings).append(f'{name} missing')
    if problems.get('waiting'):
        errors.append('filter diverged: re-initialising at the next rest')
    elif problems.get('divergence'):
        warnings.append(f'filter diverged {problems["divergence"]}x and re-initialised')
    if problems.get('nonfinite'):
        errors.append(f'{problems["nonfinite"]} non-finite estimate(s) withheld')
    imu_flowing = states['imu'].status == 'ok' and states['imu'].count > 0
    if imu_flowing and outputs == 0:
        (errors if had_output and not resets else warnings).append(
            'no estimate in the last period' if had_output else 'filter initialising')
    if monitor.first_receipt is None:
        warnings.append('waiting for input')
    if resets:
        warnings.append(f'filter reset {resets}x (clock jump)')
    for key in ('rejected', 'late', 'duplicate', 'future'):
        if problems.get(key):
            warnings.append(f'{problems[key]} {key} message(s)')
    if errors:
        return ERROR, '; '.join(errors + warnings)
    if warnings:
        return WARN, '; '.join(warnings)
    return OK, 'estimating'
