"""The per-step messages of the graph as CDR bytes, without rclpy message objects: encoders
that patch pre-built byte templates (stamp and values at fixed offsets) and decoders that read
the fields with :mod:`struct` and numpy.

The layout is XCDR1 little-endian as rmw serialises it (``rclpy.serialization``): a 4-byte
encapsulation header ``00 01 00 00``, then the fields in order, each aligned to its size
counted from the end of that header; a string is a uint32 length (with its NUL), the bytes and
a NUL; a sequence a uint32 count and its elements (an empty one unaligned). The padding
bytes are written as zeros (rmw leaves whatever its buffer held there, and may leave up to
:data:`TRAILING` unused bytes at the end).

Decoders raise :class:`~msg_config.topics.MessageError` on anything that does not fit the
type (another encapsulation, a truncated buffer, a count beyond it, a string without its NUL
or not UTF-8) and return views with the attribute names of the ROS messages (``header.stamp.
sec``, ``pose.position.x``, ``name``, ``data``), so that the conversions of
:mod:`msg_config.topics` read them as they read the messages.
"""
from __future__ import annotations

import struct
from types import SimpleNamespace
from typing import Sequence

import numpy as np

from msg_config.topics import MessageError

HEADER = b"\x00\x01\x00\x00"          #: CDR, little-endian, no options
_U32 = struct.Struct("<I")
_TIME = struct.Struct("<iI")
_NS = 1_000_000_000
#: Bytes a buffer may hold after the message: rmw_fastrtps sizes it with up to 8 to spare
#: (after an empty sequence).
TRAILING = 8


# --- writing ------------------------------------------------------------------------------
class _Builder:
    """A CDR buffer being written: aligned primitives, strings and sequences."""

    def __init__(self) -> None:
        self.buf = bytearray(HEADER)
        self.padding: list[int] = []

    def align(self, size: int) -> int:
        pad = -(len(self.buf) - 4) % size
        self.padding += range(len(self.buf), len(self.buf) + pad)
        self.buf += bytes(pad)
        return len(self.buf)

    def u32(self, value: int) -> int:
        at = self.align(4)
        self.buf += _U32.pack(value)
        return at

    def time(self) -> int:
        at = self.align(4)
        self.buf += bytes(8)
        return at

    def string(self, text: str) -> None:
        data = text.encode()
        self.u32(len(data) + 1)
        self.buf += data + b"\x00"

    def doubles(self, count: int) -> int:
        """``count`` zero doubles (aligned); their offset."""
        at = self.align(8)
        self.buf += bytes(8 * count)
        return at

    def sequence(self, count: int) -> int:
        """A double sequence of ``count`` zeros; the offset of its data."""
        self.u32(count)
        return self.doubles(count) if count else len(self.buf)   # empty: no alignment


def _header(b: _Builder, frame: str) -> int:
    at = b.time()
    b.string(frame)
    return at


class Template:
    """A pre-built message: :meth:`fill` writes the stamp (if the type has one) and the float
    values at their offsets into a copy of the template and returns the bytes. ``padding``:
    the offsets of the alignment bytes."""

    def __init__(self, b: _Builder, stamp: int | None, blocks: Sequence[tuple[int, int]]):
        self.template, self.padding = bytes(b.buf), tuple(b.padding)
        self.stamp = stamp
        self.blocks = tuple(blocks)           # (offset, count) of each float block
        self.size = sum(count for _, count in blocks)

    def fill(self, stamp_ns: int | None, *values) -> bytes:
        """The message stamped ``stamp_ns`` with one array-like per block."""
        buf = bytearray(self.template)
        if self.stamp is not None:
            sec, nanosec = divmod(stamp_ns, _NS)
            _TIME.pack_into(buf, self.stamp, sec, nanosec)
        for (at, count), block in zip(self.blocks, values):
            data = np.ascontiguousarray(block, dtype="<f8").ravel()
            if data.size != count:
                raise MessageError(f"{data.size} values for a block of {count}")
            buf[at:at + 8 * count] = data.tobytes()
        return bytes(buf)


def clock_template() -> Template:
    """rosgraph_msgs/Clock: the stamp only."""
    b = _Builder()
    return Template(b, b.time(), ())


def pose_template(frame: str) -> Template:
    """geometry_msgs/PoseStamped: blocks position (3), orientation (4)."""
    b = _Builder()
    stamp = _header(b, frame)
    return Template(b, stamp, ((b.doubles(3), 3), (b.doubles(4), 4)))


def twist_template(frame: str) -> Template:
    """geometry_msgs/TwistStamped: blocks linear (3), angular (3)."""
    b = _Builder()
    stamp = _header(b, frame)
    return Template(b, stamp, ((b.doubles(3), 3), (b.doubles(3), 3)))


wrench_template = twist_template   #: geometry_msgs/WrenchStamped: force (3), torque (3)


def joint_state_template(names: Sequence[str]) -> Template:
    """sensor_msgs/JointState of ``names``: blocks position, velocity, effort (one each)."""
    b = _Builder()
    stamp = _header(b, "")
    b.u32(len(names))
    for name in names:
        b.string(name)
    count = len(names)
    return Template(b, stamp, [(b.sequence(count), count) for _ in range(3)])


def multi_array_template(dims: Sequence[tuple[str, int, int]], count: int) -> Template:
    """std_msgs/Float64MultiArray with layout ``dims`` ((label, size, stride) each,
    data_offset 0) and ``count`` values: one block, the data."""
    b = _Builder()
    b.u32(len(dims))
    for label, size, stride in dims:
        b.string(label)
        b.u32(size)
        b.u32(stride)
    b.u32(0)
    return Template(b, None, ((b.sequence(count), count),))


# --- reading ------------------------------------------------------------------------------
class _Reader:
    """A CDR buffer being read; every read checks that the buffer holds it."""

    def __init__(self, data: bytes | memoryview, what: str):
        self.data, self.what = memoryview(data), what
        if len(self.data) < 4 or bytes(self.data[:2]) != HEADER[:2]:
            raise MessageError(f"{what}: not little-endian CDR "
                               f"({bytes(self.data[:4]).hex() or 'empty'})")
        self.at = 4

    def _take(self, size: int, align: int) -> int:
        at = self.at + (-(self.at - 4) % align)
        if at + size > len(self.data):
            raise MessageError(f"{self.what}: truncated ({len(self.data)} bytes, {at + size} "
                               f"needed)")
        self.at = at + size
        return at

    def u32(self) -> int:
        return _U32.unpack_from(self.data, self._take(4, 4))[0]

    def time(self) -> SimpleNamespace:
        sec, nanosec = _TIME.unpack_from(self.data, self._take(8, 4))
        return SimpleNamespace(sec=sec, nanosec=nanosec)

    def string(self) -> str:
        size = self.u32()
        if size == 0:
            raise MessageError(f"{self.what}: a string of length 0 (no NUL)")
        at = self._take(size, 1)
        raw = bytes(self.data[at:at + size])
        if raw[-1] != 0:
            raise MessageError(f"{self.what}: a string without its NUL")
        try:
            return raw[:-1].decode()
        except UnicodeDecodeError as exc:
            raise MessageError(f"{self.what}: a string that is not UTF-8 ({exc})") from None

    def doubles(self, count: int) -> np.ndarray:
        if count == 0:                  # an empty sequence is not aligned
            return np.empty(0)
        at = self._take(8 * count, 8)
        return np.frombuffer(self.data, "<f8", count, at)

    def sequence(self) -> np.ndarray:
        count = self.u32()
        if 8 * count > len(self.data):
            raise MessageError(f"{self.what}: {count} values in {len(self.data)} bytes")
        return self.doubles(count)

    def header(self) -> SimpleNamespace:
        return SimpleNamespace(stamp=self.time(), frame_id=self.string())

    def end(self) -> None:
        if len(self.data) - self.at > TRAILING:
            raise MessageError(f"{self.what}: {len(self.data) - self.at} bytes after the "
                               "message")


def _vector(values: np.ndarray) -> SimpleNamespace:
    x, y, z = values.tolist()
    return SimpleNamespace(x=x, y=y, z=z)


# --- the decoders' fast path ----------------------------------------------------------------
# A stream of one topic repeats one layout: the same length and the same bytes but for the
# stamp and the numbers. Each decoder remembers the layout of the last buffer it read in full
# (_LAYOUTS[kind]: length, the checked byte ranges and their bytes, and what the full read
# found there) and reads a buffer that matches it at its offsets only; anything else is read
# in full, and checked.
_LAYOUTS: dict[str, tuple] = {}
_D3, _D4, _D6 = struct.Struct("<3d"), struct.Struct("<4d"), struct.Struct("<6d")


def _layout(kind: str, data, ranges: tuple[tuple[int, int], ...], found) -> None:
    _LAYOUTS[kind] = (len(data), tuple((a, b, bytes(data[a:b])) for a, b in ranges), found)


def _known(kind: str, data):
    """What the full read of this layout found, if ``data`` has the layout; else None."""
    hit = _LAYOUTS.get(kind)
    if hit is None or len(data) != hit[0]:
        return None
    for a, b, raw in hit[1]:
        if data[a:b] != raw:
            return None
    return hit[2]


def _stamp(data) -> SimpleNamespace:
    sec, nanosec = _TIME.unpack_from(data, 4)
    return SimpleNamespace(sec=sec, nanosec=nanosec)


def _stamped_layout(kind: str, data, header: SimpleNamespace, end: int) -> None:
    """Remember a stamped message whose numbers follow its header from ``end`` on."""
    frame_end = 16 + _U32.unpack_from(data, 12)[0]
    _layout(kind, data, ((0, 4), (12, frame_end)), (header.frame_id, end))


def clock(data: bytes) -> SimpleNamespace:
    """rosgraph_msgs/Clock: ``clock.sec``, ``clock.nanosec``."""
    r = _Reader(data, "clock")
    out = SimpleNamespace(clock=r.time())
    r.end()
    return out


def pose(data: bytes) -> SimpleNamespace:
    """geometry_msgs/PoseStamped: ``header``, ``pose.position``, ``pose.orientation``."""
    if (known := _known("pose", data)) is not None:
        frame, at = known
        x, y, z = _D3.unpack_from(data, at)
        qx, qy, qz, qw = _D4.unpack_from(data, at + 24)
        return SimpleNamespace(
            header=SimpleNamespace(stamp=_stamp(data), frame_id=frame),
            pose=SimpleNamespace(position=SimpleNamespace(x=x, y=y, z=z),
                                 orientation=SimpleNamespace(x=qx, y=qy, z=qz, w=qw)))
    r = _Reader(data, "pose")
    header = r.header()
    position = _vector(r.doubles(3))
    at = r.at - 24
    x, y, z, w = r.doubles(4).tolist()
    r.end()
    _stamped_layout("pose", data, header, at)
    return SimpleNamespace(header=header, pose=SimpleNamespace(
        position=position, orientation=SimpleNamespace(x=x, y=y, z=z, w=w)))


def _two_vectors(kind: str, data, first: str, second: str, body: str) -> SimpleNamespace:
    if (known := _known(kind, data)) is not None:
        frame, at = known
        a, b, c, d, e, f = _D6.unpack_from(data, at)
        return SimpleNamespace(header=SimpleNamespace(stamp=_stamp(data), frame_id=frame),
                               **{body: SimpleNamespace(**{
                                   first: SimpleNamespace(x=a, y=b, z=c),
                                   second: SimpleNamespace(x=d, y=e, z=f)})})
    r = _Reader(data, kind)
    header = r.header()
    u = r.doubles(3)
    at = r.at - 24
    v = r.doubles(3)
    r.end()
    _stamped_layout(kind, data, header, at)
    return SimpleNamespace(header=header, **{body: SimpleNamespace(
        **{first: _vector(u), second: _vector(v)})})


def twist(data: bytes) -> SimpleNamespace:
    """geometry_msgs/TwistStamped: ``header``, ``twist.linear``, ``twist.angular``."""
    return _two_vectors("twist", data, "linear", "angular", "twist")


def wrench(data: bytes) -> SimpleNamespace:
    """geometry_msgs/WrenchStamped: ``header``, ``wrench.force``, ``wrench.torque``."""
    return _two_vectors("wrench", data, "force", "torque", "wrench")


def _doubles_at(data, count: int, at: int) -> np.ndarray:
    return np.frombuffer(data, "<f8", count, at) if count else np.empty(0)


def joint_state(data: bytes) -> SimpleNamespace:
    """sensor_msgs/JointState: ``header``, ``name`` (list), ``position``, ``velocity``,
    ``effort`` (float arrays, read-only views of ``data``)."""
    if (known := _known("joint_states", data)) is not None:
        frame, names, (p, v, e) = known
        return SimpleNamespace(header=SimpleNamespace(stamp=_stamp(data), frame_id=frame),
                               name=list(names), position=_doubles_at(data, *p),
                               velocity=_doubles_at(data, *v), effort=_doubles_at(data, *e))
    r = _Reader(data, "joint_states")
    header = r.header()
    count = r.u32()
    if 5 * count > len(r.data):
        raise MessageError(f"joint_states: {count} names in {len(r.data)} bytes")
    names = [r.string() for _ in range(count)]
    ranges, blocks, arrays = [(0, 4), (12, r.at)], [], []
    for _ in range(3):
        count_at = r.at + (-(r.at - 4) % 4)
        arrays.append(r.sequence())
        ranges.append((count_at, count_at + 4))
        blocks.append((arrays[-1].size, r.at - 8 * arrays[-1].size))
    r.end()
    out = SimpleNamespace(header=header, name=names, position=arrays[0], velocity=arrays[1],
                          effort=arrays[2])
    _layout("joint_states", data, tuple(ranges), (header.frame_id, tuple(names), tuple(blocks)))
    return out


def multi_array(data: bytes) -> SimpleNamespace:
    """std_msgs/Float64MultiArray: ``layout.dim`` (label, size, stride each),
    ``layout.data_offset``, ``data`` (a read-only float array). Buffers of a layout read
    before share its ``layout.dim`` entries."""
    if (known := _known("float64 array", data)) is not None:
        dims, offset, (count, at) = known
        return SimpleNamespace(layout=SimpleNamespace(dim=list(dims), data_offset=offset),
                               data=_doubles_at(data, count, at))
    r = _Reader(data, "float64 array")
    count = r.u32()
    if 12 * count > len(r.data):
        raise MessageError(f"float64 array: {count} dimensions in {len(r.data)} bytes")
    dims = [SimpleNamespace(label=r.string(), size=r.u32(), stride=r.u32())
            for _ in range(count)]
    layout = SimpleNamespace(dim=dims, data_offset=r.u32())
    values = r.sequence()
    out = SimpleNamespace(layout=layout, data=values)
    r.end()
    at = r.at - 8 * values.size
    _layout("float64 array", data, ((0, at if values.size else r.at),),
            (tuple(dims), layout.data_offset, (values.size, at)))
    return out
