"""A tiny CDR (XCDR1, little/big endian) codec for ROS 2 ``geometry_msgs/msg/PoseStamped``.

Enough to read and write PoseStamped in MCAP without a ROS install. Layout after the 4-byte
encapsulation header (``00 01 00 00`` = little endian), with alignment counted from the end
of that header: ``int32 sec, uint32 nanosec, uint32 len, frame_id bytes + NUL,
pad to 8, float64 position x y z, float64 orientation x y z w``.
"""

from __future__ import annotations

import struct

#: The ``ros2msg`` schema text of geometry_msgs/msg/PoseStamped (with its dependencies).
POSE_STAMPED_SCHEMA = """std_msgs/Header header
geometry_msgs/Pose pose
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: geometry_msgs/Pose
Point position
Quaternion orientation
================================================================================
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z
================================================================================
MSG: geometry_msgs/Quaternion
float64 x 0
float64 y 0
float64 z 0
float64 w 1
"""
POSE_STAMPED_NAME = "geometry_msgs/msg/PoseStamped"
_CDR_LE = b"\x00\x01\x00\x00"
_CDR_BE = b"\x00\x00\x00\x00"


def encode_pose_stamped(sec: int, nanosec: int, frame_id: str,
                        position: tuple[float, float, float],
                        quat_xyzw: tuple[float, float, float, float]) -> bytes:
    """Serialise a PoseStamped as little-endian CDR.

    Example:
        >>> b = encode_pose_stamped(1, 2, "world", (0.1, 0.2, 0.3), (0.0, 0.0, 0.0, 1.0))
        >>> decode_pose_stamped(b)
        (1, 2, 'world', (0.1, 0.2, 0.3), (0.0, 0.0, 0.0, 1.0))
    """
    fid = frame_id.encode("utf-8") + b"\x00"
    body = struct.pack("<iII", int(sec), int(nanosec), len(fid)) + fid
    body += b"\x00" * ((-len(body)) % 8)
    body += struct.pack("<7d", *position, *quat_xyzw)
    return _CDR_LE + body


def decode_pose_stamped(data: bytes) -> tuple[int, int, str, tuple[float, ...], tuple[float, ...]]:
    """Deserialise a CDR PoseStamped: ``(sec, nanosec, frame_id, position, quat_xyzw)``.

    Raises:
        ValueError: not CDR, or too short.
    """
    if len(data) < 4 or data[:4] not in (_CDR_LE, _CDR_BE, b"\x00\x01\x00\x01",
                                         b"\x00\x00\x00\x01"):
        raise ValueError("not a CDR message (bad encapsulation header)")
    e = "<" if data[1] == 1 else ">"
    body = memoryview(data)[4:]
    if len(body) < 12:
        raise ValueError(f"message too short ({len(data)} bytes)")
    sec, nanosec, n = struct.unpack_from(e + "iII", body, 0)
    off = 12 + n
    if n < 1 or off > len(body):
        raise ValueError("bad frame_id length")
    frame_id = bytes(body[12:off - 1]).decode("utf-8", errors="replace")
    off += (-off) % 8
    if off + 56 > len(body):
        raise ValueError(f"message too short ({len(data)} bytes) for a PoseStamped")
    vals = struct.unpack_from(e + "7d", body, off)
    return sec, nanosec, frame_id, tuple(vals[:3]), tuple(vals[3:])
