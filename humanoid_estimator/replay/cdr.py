"""Fast CDR decoding and encoding of the fixed-layout messages of the bag contract.

rosbags' generic deserialiser costs 10-40 us per message (a JointState's 32 name strings
dominate); at 1 kHz on five topics that alone would cap the replay near real time. These
decoders read the few fields the harness uses with ``struct``/``numpy`` straight from the
little-endian CDR bytes and return light objects with the same field names as the ROS messages,
so ``core.convert`` and ``replay.groundtruth`` consume them unchanged. Anything unexpected (a
big-endian payload, a short buffer) raises :class:`CdrError`; the caller falls back to rosbags.
Tests cross-check every decoder and the Odometry encoder against rosbags.

Bulk decoding: within one topic of a bag the messages usually share their byte length and
everything but the stamp and the numbers (frame_id, joint names, array lengths). A
:class:`Layout`, taken from one message, says where those repeated bytes and the float64 fields
are; :func:`matching` finds the messages of a batch that have that layout, and
:func:`gather_f8` / :func:`gather_stamps` read their fields for all of them with a few numpy
calls. Messages that differ in any repeated byte are left to the per-message decoders.

CDR (XCDR1) as ROS 2 writes it: a 4-byte encapsulation header (``00 01 00 00`` for little
endian), then the fields, each aligned to its size relative to the end of that header; strings
are a uint32 length (including the NUL) and the bytes; sequences a uint32 count, then elements.
"""

from __future__ import annotations

import struct
from typing import Any, NamedTuple

import numpy as np

from humanoid_estimator.core.errors import BagError

LE_HEADER = b'\x00\x01\x00\x00'
_U32 = struct.Struct('<I')
_TIME = struct.Struct('<iI')
# Imu after the header: orientation 4, cov 9, angular 3, cov 9, linear 3, cov 9 float64; only
# the rates are read (pad bytes skip the rest, and the length check still covers all 37).
_IMU = struct.Struct('<104x3d72x3d72x')
_WRENCH = struct.Struct('<6d')     # force 3, torque 3
_ODOM = struct.Struct('<85d')      # pose 7, cov 36, twist 6, cov 36


class CdrError(BagError):
    """A payload does not have the layout the fast decoder expects."""


class Time:
    """builtin_interfaces/Time fields."""

    __slots__ = ('sec', 'nanosec')

    def __init__(self, sec: int, nanosec: int):
        self.sec = sec
        self.nanosec = nanosec


class Header:
    """std_msgs/Header fields."""

    __slots__ = ('stamp', 'frame_id')

    def __init__(self, stamp: Time, frame_id: str):
        self.stamp = stamp
        self.frame_id = frame_id


class Vector3:
    """geometry_msgs/Vector3 fields."""

    __slots__ = ('x', 'y', 'z')

    def __init__(self, x: float, y: float, z: float):
        self.x = x
        self.y = y
        self.z = z


class ImuMsg:
    """The sensor_msgs/Imu fields the harness reads."""

    __slots__ = ('header', 'angular_velocity', 'linear_acceleration')

    def __init__(self, header: Header, angular_velocity: Vector3,
                 linear_acceleration: Vector3):
        self.header = header
        self.angular_velocity = angular_velocity
        self.linear_acceleration = linear_acceleration


class Wrench:
    """geometry_msgs/Wrench fields."""

    __slots__ = ('force', 'torque')

    def __init__(self, force: Vector3, torque: Vector3):
        self.force = force
        self.torque = torque


class WrenchStampedMsg:
    """geometry_msgs/WrenchStamped fields."""

    __slots__ = ('header', 'wrench')

    def __init__(self, header: Header, wrench: Wrench):
        self.header = header
        self.wrench = wrench


class JointStateMsg:
    """sensor_msgs/JointState fields (arrays are read-only views of the payload)."""

    __slots__ = ('header', 'name', 'position', 'velocity', 'effort')

    def __init__(self, header: Header, name: tuple[str, ...], position: np.ndarray,
                 velocity: np.ndarray, effort: np.ndarray):
        self.header = header
        self.name = name
        self.position = position
        self.velocity = velocity
        self.effort = effort


def _align(off: int, size: int) -> int:
    return off + (-(off - 4)) % size


def _check(buf: bytes | memoryview) -> None:
    if len(buf) < 4 or buf[0] != 0 or buf[1] != 1:
        raise CdrError('not a little-endian CDR payload')


def _string(buf: bytes | memoryview, off: int) -> tuple[str, int]:
    off = _align(off, 4)
    (n,) = _U32.unpack_from(buf, off)
    off += 4
    if n == 0 or off + n > len(buf):
        raise CdrError('bad string length')
    try:
        return bytes(buf[off:off + n - 1]).decode(), off + n
    except UnicodeDecodeError as err:       # a corrupted payload
        raise CdrError(f'string is not UTF-8: {err}') from None


_HEADER = struct.Struct('<iII')   # stamp sec, nanosec, frame_id length (offset 4: aligned)
_FRAMES: dict[bytes, str] = {}   # frame_id bytes -> str (a bag holds a handful of frames)


def _header(buf: bytes | memoryview) -> tuple[Header, int]:
    sec, nanosec, raw, end = header_fields(buf)
    frame = _FRAMES.get(raw)
    if frame is None:
        try:
            frame = raw.decode()
        except UnicodeDecodeError as err:   # a corrupted payload
            raise CdrError(f'frame_id is not UTF-8: {err}') from None
        if len(_FRAMES) < 256:
            _FRAMES[raw] = frame
    return Header(Time(sec, nanosec), frame), end


def header_fields(buf: bytes | memoryview) -> tuple[int, int, bytes, int]:
    """Return the std_msgs/Header of a payload as plain values, without message objects.

    Returns:
        (stamp sec, stamp nanosec, frame_id as bytes, offset of the field after the header).

    Raises:
        CdrError: Not a little-endian payload, or the header does not fit.

    """
    _check(buf)
    try:
        sec, nanosec, n = _HEADER.unpack_from(buf, 4)
    except struct.error as err:
        raise CdrError('payload too short for a Header') from err
    end = 16 + n
    if n == 0 or end > len(buf):
        raise CdrError('bad frame_id length')
    return sec, nanosec, bytes(buf[16:end - 1]), end


def align8(off: int) -> int:
    """Return ``off`` aligned for an 8-byte field (CDR alignment counts from the header)."""
    return _align(off, 8)


def decode_imu(buf: bytes | memoryview) -> ImuMsg:
    """Decode a sensor_msgs/Imu payload (header, angular_velocity, linear_acceleration)."""
    try:
        header, off = _header(buf)
        v = _IMU.unpack_from(buf, _align(off, 8))
    except struct.error as err:
        raise CdrError(f'Imu payload too short: {err}') from err
    return ImuMsg(header, Vector3(v[0], v[1], v[2]), Vector3(v[3], v[4], v[5]))


def decode_wrench(buf: bytes | memoryview) -> WrenchStampedMsg:
    """Decode a geometry_msgs/WrenchStamped payload."""
    try:
        header, off = _header(buf)
        v = _WRENCH.unpack_from(buf, _align(off, 8))
    except struct.error as err:
        raise CdrError(f'WrenchStamped payload too short: {err}') from err
    return WrenchStampedMsg(header, Wrench(Vector3(v[0], v[1], v[2]), Vector3(v[3], v[4], v[5])))


def decode_odometry(buf: bytes | memoryview) -> tuple[float, tuple[float, ...]]:
    """Decode a nav_msgs/Odometry payload.

    Returns:
        (stamp [s], 85 floats: position 3, orientation xyzw 4, pose covariance 36, linear 3,
        angular 3, twist covariance 36).

    """
    try:
        sec, nanosec, _, off = header_fields(buf)
        _, off = _string(buf, off)          # child_frame_id
        values = _ODOM.unpack_from(buf, _align(off, 8))
    except struct.error as err:
        raise CdrError(f'Odometry payload too short: {err}') from err
    return sec + nanosec * 1e-9, values


def decode_bool(buf: bytes | memoryview) -> bool:
    """Decode a std_msgs/Bool payload."""
    _check(buf)
    if len(buf) < 5:
        raise CdrError('Bool payload too short')
    return buf[4] != 0


class JointStateDecoder:
    """Decode sensor_msgs/JointState payloads, parsing the name list once per distinct list.

    The bytes of the previous payload's name block are kept: a payload whose name block is
    byte-identical reuses the parsed names (a robot's joint list does not change).
    """

    def __init__(self) -> None:
        self._names_bytes = b''
        self._names: tuple[str, ...] = ()

    def _names_at(self, buf: bytes | memoryview, off: int) -> tuple[tuple[str, ...], int]:
        cached = self._names_bytes
        end = off + len(cached)
        if cached and bytes(buf[off:end]) == cached:
            return self._names, end
        start = off
        off = _align(off, 4)
        (count,) = _U32.unpack_from(buf, off)
        off += 4
        names = []
        for _ in range(count):
            name, off = _string(buf, off)
            names.append(name)
        self._names_bytes = bytes(buf[start:off])
        self._names = tuple(names)
        return self._names, off

    def _array(self, buf: bytes | memoryview, off: int) -> tuple[np.ndarray, int]:
        off = _align(off, 4)
        (count,) = _U32.unpack_from(buf, off)
        off += 4
        if count:
            off = _align(off, 8)
        if off + 8 * count > len(buf):
            raise CdrError('JointState array beyond the payload')
        return np.frombuffer(buf, '<f8', count, off), off + 8 * count

    def __call__(self, buf: bytes | memoryview) -> JointStateMsg:
        """Decode one payload."""
        try:
            header, off = _header(buf)
            names, off = self._names_at(buf, off)
            position, off = self._array(buf, off)
            velocity, off = self._array(buf, off)
            effort, off = self._array(buf, off)
        except struct.error as err:
            raise CdrError(f'JointState payload too short: {err}') from err
        return JointStateMsg(header, names, position, velocity, effort)


class Layout(NamedTuple):
    """Where the fields lie in payloads that repeat one message's layout.

    Attributes:
        size: Payload length [bytes].
        fixed: (offset, bytes) ranges every message of the layout repeats exactly
            (encapsulation, frame_id, names, array lengths, padding).
        values: Offset of the block of float64 fields.
        count: Number of float64 words in that block (array-length words between arrays
            included; they are also in ``fixed``).
        frame: header.frame_id as bytes.
        names: JointState names (empty for other types).
        arrays: JointState: word offsets of position, velocity and effort in the block, and
            the effort count (0 or the name count); empty for other types.

    """

    size: int
    fixed: tuple[tuple[int, bytes], ...]
    values: int
    count: int
    frame: bytes
    names: tuple[str, ...] = ()
    arrays: tuple[int, ...] = ()


def _fixed_layout(buf: bytes, values: int, count: int, frame: bytes) -> Layout | None:
    if len(buf) != values + 8 * count:
        return None
    return Layout(len(buf), ((0, bytes(buf[0:4])), (12, bytes(buf[12:values]))), values, count,
                  frame)


def _stamped_layout(buf: bytes, count: int) -> Layout | None:
    """Return the layout of a header followed by ``count`` float64, or None."""
    try:
        _, _, frame, off = header_fields(buf)
    except CdrError:
        return None
    return _fixed_layout(buf, _align(off, 8), count, frame)


def imu_layout(buf: bytes) -> Layout | None:
    """Return the layout of a sensor_msgs/Imu payload (37 float64 after the header), or None."""
    return _stamped_layout(buf, 37)


def wrench_layout(buf: bytes) -> Layout | None:
    """Return the layout of a geometry_msgs/WrenchStamped payload (6 float64), or None."""
    return _stamped_layout(buf, 6)


def odometry_layout(buf: bytes) -> Layout | None:
    """Return the layout of a nav_msgs/Odometry payload (85 float64 after both ids), or None."""
    try:
        _, _, frame, off = header_fields(buf)
        _, off = _string(buf, off)
    except (CdrError, struct.error):
        return None
    return _fixed_layout(buf, _align(off, 8), 85, frame)


def joint_state_layout(buf: bytes) -> Layout | None:
    """Return the layout of a sensor_msgs/JointState payload, or None.

    None also when position or velocity does not have one value per name, or effort is
    neither empty nor one per name (the per-message path decides about those).
    """
    try:
        _, _, frame, off = header_fields(buf)
        names, off = JointStateDecoder()._names_at(buf, off)
        n = len(names)
        bounds = []
        for _ in range(3):
            off = _align(off, 4)
            (count,) = _U32.unpack_from(buf, off)
            off += 4
            if count:
                off = _align(off, 8)
            bounds.append((off, count))
            off += 8 * count
    except (CdrError, struct.error):
        return None
    (p0, np_), (v0, nv), (e0, ne) = bounds
    if n == 0 or np_ != n or nv != n or ne not in (0, n) or off != len(buf):
        return None
    pos_end, vel_end = p0 + 8 * n, v0 + 8 * n
    end = e0 + 8 * ne if ne else vel_end
    fixed = ((0, bytes(buf[0:4])), (12, bytes(buf[12:p0])), (pos_end, bytes(buf[pos_end:v0])),
             (vel_end, bytes(buf[vel_end:e0 if ne else len(buf)])))
    return Layout(len(buf), fixed, p0, (end - p0) // 8, frame, names,
                  (0, (v0 - p0) // 8, (e0 - p0) // 8, ne))


def matching(buf: bytes, arr: np.ndarray, start: np.ndarray, size: np.ndarray,
             layout: Layout) -> np.ndarray:
    """Return which payloads repeat ``layout`` byte for byte outside the stamp and the values.

    Args:
        buf: The batch's bytes.
        arr: ``buf`` as a uint8 array.
        start: Payload offsets in ``buf`` (n,).
        size: Payload lengths (n,).
        layout: The layout to match.

    Returns:
        (n,) bool.

    """
    ok = size == layout.size
    for off, ref in layout.fixed:
        if not ref:
            continue
        if len(ref) <= 64:
            cols = arr[start[:, None] + (off + np.arange(len(ref)))]
            ok &= (cols == np.frombuffer(ref, np.uint8)).all(axis=1)
        else:       # a name list: compare slices, no large index arrays
            end = off + len(ref)
            ok &= np.fromiter((buf[s + off:s + end] == ref for s in start.tolist()), bool,
                              start.size)
    return ok


def gather_f8(arr: np.ndarray, at: np.ndarray, words: np.ndarray) -> np.ndarray:
    """Return little-endian float64 words of payloads in a uint8 array.

    Args:
        arr: The batch's bytes as uint8.
        at: Per payload, the offset of its word 0 (n,).
        words: Word indices to read, the same for every payload (m,).

    Returns:
        (n, m) float64, a new C-contiguous array: column j is word ``words[j]``.

    """
    out = np.empty((at.size, words.size))
    if not at.size:
        return out
    residue = at % 8
    for r in np.unique(residue).tolist():
        view = np.frombuffer(arr, '<f8', (arr.size - r) // 8, r)
        if r == residue[0] and (residue == r).all():
            return view[((at - r) // 8)[:, None] + words]
        sel = residue == r
        out[sel] = view[((at[sel] - r) // 8)[:, None] + words]
    return out


def gather_stamps(arr: np.ndarray, start: np.ndarray) -> np.ndarray:
    """Return header.stamp in seconds (sec + nanosec * 1e-9, as per message) of payloads (n,)."""
    at = start + 4
    words = np.empty((at.size, 2), dtype=np.uint32)
    residue = at % 4
    for r in np.unique(residue).tolist():
        view = np.frombuffer(arr, '<u4', (arr.size - r) // 4, r)
        sel = residue == r
        words[sel] = view[((at[sel] - r) // 4)[:, None] + np.arange(2)]
    return words[:, 0].view(np.int32) + words[:, 1] * 1e-9


class OdometryEncoder:
    """Serialise nav_msgs/Odometry with fixed frame ids into CDR bytes (little endian).

    Args:
        frame_id: header.frame_id.
        child_frame_id: child_frame_id.

    Attributes:
        values: (85,) float64 the next :meth:`encode` serialises, in message order: position,
            quaternion, pose covariance (row-major), linear, angular, twist covariance.

    """

    def __init__(self, frame_id: str, child_frame_id: str):
        head = bytearray()
        for text in (frame_id, child_frame_id):
            while (len(head) + 8) % 4:
                head += b'\x00'
            data = text.encode() + b'\x00'
            head += _U32.pack(len(data)) + data
        while (len(head) + 8) % 8:
            head += b'\x00'
        self._ids = bytes(head)                          # after the stamp, up to the values
        self._offset = len(LE_HEADER) + _TIME.size + len(head)
        self._template = LE_HEADER + b'\x00' * _TIME.size + self._ids + b'\x00' * (85 * 8)
        self.values = np.zeros(85)

    def encode(self, sec: int, nanosec: int) -> bytes:
        """Return the CDR bytes of one message stamped (sec, nanosec) holding ``values``."""
        return b''.join((LE_HEADER, _TIME.pack(sec, nanosec), self._ids, self.values.tobytes()))

    def __call__(self, sec: int, nanosec: int, position: np.ndarray, quaternion: np.ndarray,
                 pose_covariance: np.ndarray, linear: np.ndarray, angular: np.ndarray,
                 twist_covariance: np.ndarray) -> bytes:
        """Return the CDR bytes of one message (covariances row-major, 36 values)."""
        np.concatenate((position, quaternion, np.ravel(pose_covariance), linear, angular,
                        np.ravel(twist_covariance)), out=self.values)
        return self.encode(sec, nanosec)

    def many(self, sec: np.ndarray, nanosec: np.ndarray, values: np.ndarray) -> list[bytes]:
        """Return the CDR bytes of many messages.

        Args:
            sec: Stamp seconds (n,), within int32.
            nanosec: Stamp nanoseconds (n,).
            values: (n, 85) fields in message order: position, quaternion, pose covariance
                (row-major), linear, angular, twist covariance.

        """
        n = sec.size
        template = np.frombuffer(self._template, np.uint8)
        out = np.empty((n, template.size), dtype=np.uint8)
        out[:] = template
        out[:, 4:8] = sec.astype('<i4').view(np.uint8).reshape(n, 4)
        out[:, 8:12] = nanosec.astype('<u4').view(np.uint8).reshape(n, 4)
        out[:, self._offset:] = np.ascontiguousarray(values, dtype='<f8').view(
            np.uint8).reshape(n, 85 * 8)
        return split_rows(out)


def split_rows(rows: np.ndarray) -> list[bytes]:
    """Return the rows of a 2-D uint8 array as one bytes object each."""
    blob = rows.tobytes()
    width = rows.shape[1]
    return [blob[i:i + width] for i in range(0, len(blob), width)]


def encode_bool(value: bool) -> bytes:
    """Return the CDR bytes of a std_msgs/Bool."""
    return LE_HEADER + (b'\x01' if value else b'\x00')


def fallback(store: Any, data: bytes | memoryview, msgtype: str, where: str) -> Any:
    """Deserialise with rosbags (the general path); raise a BagError naming ``where``."""
    try:
        return store.deserialize_cdr(bytes(data), msgtype)
    except Exception as err:
        raise BagError(f'{where}: {msgtype} message cannot be deserialised: {err}') from err
