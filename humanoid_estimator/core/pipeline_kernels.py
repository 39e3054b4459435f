"""Compiled kernel of :meth:`humanoid_estimator.core.pipeline.Pipeline.push_many`.

:func:`schedule` runs the pipeline's admission and release rules (module docstring of
``core.pipeline``) over a batch of samples, given as arrays of stamps, stream indices and wrench
values, and returns the estimator calls the pushes would make, in order: which buffered sample to
hand over, and where an estimate is due. It stops at the first sample that one of the rare rules
would touch (a clock jump, a stamp too far ahead, a stuck or un-stuck wrench, a duplicate or late
stamp): the pipeline pushes that one the general way and carries on. What a sample is and what
the estimator does with it stay in Python; only the bookkeeping of stamps is compiled.

Layouts:

- ``fstate`` (float64, :data:`NF`): the pipeline's clocks ``F_LATEST`` (newest stamp of any
  stream), ``F_RELEASED`` (stamp of the last sample released), ``F_LAST_IMU`` (stamp of the last
  IMU sample released) [s], ``-inf`` when none; ``F_NEWEST`` + stream: newest stamp per stream
  [s], NaN when none; ``F_SINCE`` + foot: since when each foot's wrench values are constant [s];
  then the parameters ``F_TOL``, ``F_JUMP_BACK``, ``F_MAX_FUTURE``, ``F_STUCK`` (the config's
  ``time.*``) [s]. Clocks, newest stamps and constancy are updated in place.
- ``istate`` (int64, :data:`NI`): ``I_AWAITED`` + stream: 1 when the stream holds back release;
  ``I_HAS`` + foot: 1 when the foot has a wrench seen (``ebits`` valid); ``I_REPORTED`` + foot: 1
  when that foot is reported stuck; ``I_NBUF``: samples buffered (in and out); ``I_NOPS``,
  ``I_IMU``: out, calls written to ``ops``, 1 when an IMU sample was admitted.
- ``ebits`` (int64, (2, 6)): per foot, the bits of the last wrench values (force, torque).
- The buffer, a binary heap of ``(heap_t, heap_key)`` ordered as the pipeline's heap: stamp,
  then IMU before the others, then arrival; ``heap_key`` = ``IMU_LAST`` (1 for a non-IMU
  sample) times 2**40 plus the sample's index (samples buffered before the batch first, in heap
  order, then the batch's own, offset by the count of those).
- ``ops`` (int64): the calls, a sample index to hand over or ``EMIT`` for an estimate.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

IMU, JOINTS, LEFT, RIGHT = range(4)     # stream indices (core.pipeline.STREAMS)
F_LATEST, F_RELEASED, F_LAST_IMU = 0, 1, 2
F_NEWEST = 3        # + stream
F_SINCE = 7         # + foot (0 left, 1 right)
F_TOL, F_JUMP_BACK, F_MAX_FUTURE, F_STUCK = 9, 10, 11, 12
NF = 13
I_AWAITED = 0       # + stream
I_HAS = 4           # + foot
I_REPORTED = 6      # + foot
I_NBUF, I_NOPS, I_IMU = 8, 9, 10
NI = 11
SHIFT = 40          # heap_key = (0 IMU, 1 other) << SHIFT | index
INDEX = (1 << SHIFT) - 1
EMIT = -1


@njit(cache=True, inline='always')
def _before(ta: float, ka: int, tb: float, kb: int) -> bool:
    return ta < tb or (ta == tb and ka < kb)


@njit(cache=True)
def _heap_push(heap_t: np.ndarray, heap_key: np.ndarray, n: int, t: float, key: int) -> None:
    """Add (t, key) to the heap of ``n`` items (room for one more)."""
    i = n
    while i > 0:
        parent = (i - 1) >> 1
        if not _before(t, key, heap_t[parent], heap_key[parent]):
            break
        heap_t[i] = heap_t[parent]
        heap_key[i] = heap_key[parent]
        i = parent
    heap_t[i] = t
    heap_key[i] = key


@njit(cache=True)
def _heap_pop(heap_t: np.ndarray, heap_key: np.ndarray, n: int) -> None:
    """Remove the first of the heap of ``n`` items (read it from index 0 before)."""
    n -= 1
    t, key = heap_t[n], heap_key[n]
    i = 0
    while True:
        child = 2 * i + 1
        if child >= n:
            break
        if child + 1 < n and _before(heap_t[child + 1], heap_key[child + 1], heap_t[child],
                                     heap_key[child]):
            child += 1
        if not _before(heap_t[child], heap_key[child], t, key):
            break
        heap_t[i] = heap_t[child]
        heap_key[i] = heap_key[child]
        i = child
    if n > 0:
        heap_t[i] = t
        heap_key[i] = key


@njit(cache=True)
def schedule(t: np.ndarray, stream: np.ndarray, vbits: np.ndarray, heap_t: np.ndarray,
             heap_key: np.ndarray, fstate: np.ndarray, istate: np.ndarray, ebits: np.ndarray,
             ops: np.ndarray) -> int:
    """Admit and release the batch's samples in order; return how many were admitted.

    Args:
        t: Stamps of the batch's samples [s] (n,), all finite.
        stream: Their stream indices (:data:`IMU`, :data:`JOINTS`, :data:`LEFT`,
            :data:`RIGHT`) (n,).
        vbits: Bits of the wrench samples' force and torque (n, 6) (other rows unused).
        heap_t: Buffer stamps [s], the buffered samples first (room for n more).
        heap_key: Buffer keys (module docstring), likewise.
        fstate: Clocks, newest stamps, constancy and parameters (module docstring), updated.
        istate: Awaited streams, wrench flags and counts (module docstring), updated.
        ebits: Last wrench values per foot, updated.
        ops: The calls (room for twice the buffered samples and n: each one, and as many
            estimates at most).

    Returns:
        The number of samples admitted, from the first: sample k (when k < n) is one the
        general path must take, and neither it nor any later one has been looked at.

    """
    latest = fstate[F_LATEST]
    released = fstate[F_RELEASED]
    last_imu = fstate[F_LAST_IMU]
    tol, jump_back = fstate[F_TOL], fstate[F_JUMP_BACK]
    max_future, stuck = fstate[F_MAX_FUTURE], fstate[F_STUCK]
    nbuf = istate[I_NBUF]
    nops = 0
    offset = nbuf
    n = t.size
    admitted = n
    for i in range(n):
        s = stream[i]
        ti = t[i]
        imu = s == IMU
        if imu and last_imu - ti > jump_back:
            admitted = i
            break
        if ti - latest > max_future and latest != -math.inf:
            admitted = i
            break
        foot = -1
        if s >= LEFT and stuck > 0.0:
            f = s - LEFT
            same = istate[I_HAS + f] == 1
            if same:
                for j in range(6):
                    if ebits[f, j] != vbits[i, j]:
                        same = False
                        break
            if same:
                if ti - fstate[F_SINCE + f] > stuck:
                    admitted = i
                    break
            elif istate[I_REPORTED + f] == 1:
                admitted = i
                break
            else:
                foot = f            # new values: recorded once the sample is admitted
        newest = fstate[F_NEWEST + s]
        if ti == newest or ti < released or (imu and ti <= last_imu):
            admitted = i
            break
        # Admitted.
        if imu:
            istate[I_IMU] = 1
        if foot >= 0:
            for j in range(6):
                ebits[foot, j] = vbits[i, j]
            fstate[F_SINCE + foot] = ti
            istate[I_HAS + foot] = 1
            istate[I_REPORTED + foot] = 0
        if math.isnan(newest) or ti > newest:
            fstate[F_NEWEST + s] = ti
            if ti > latest:
                latest = ti
        _heap_push(heap_t, heap_key, nbuf, ti, ((0 if imu else 1) << SHIFT) | (offset + i))
        nbuf += 1
        top = heap_t[0]
        floor = latest - tol
        if top <= floor:
            watermark = floor
        else:
            lowest = math.inf
            for a in range(4):
                if istate[I_AWAITED + a] == 1:
                    v = fstate[F_NEWEST + a]
                    if math.isnan(v):
                        lowest = -math.inf
                        break
                    lowest = min(lowest, v)
            if not (lowest > floor and top <= lowest):
                continue
            watermark = lowest
        tick = False
        while nbuf > 0 and heap_t[0] <= watermark:
            tp, key = heap_t[0], heap_key[0]
            _heap_pop(heap_t, heap_key, nbuf)
            nbuf -= 1
            released = tp
            ops[nops] = key & INDEX
            nops += 1
            if key >> SHIFT == 0:
                last_imu = tp
                tick = True
            if tick and (nbuf == 0 or heap_t[0] > tp):
                ops[nops] = EMIT
                nops += 1
                tick = False
    fstate[F_LATEST] = latest
    fstate[F_RELEASED] = released
    fstate[F_LAST_IMU] = last_imu
    istate[I_NBUF] = nbuf
    istate[I_NOPS] = nops
    return admitted
