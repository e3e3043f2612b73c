"""nodes.cdr reads what rclpy serializes: header stamps and PoseStamped, both endians."""
import math

import pytest

from formation_ros.convert import NS, yaw_quaternion
from formation_ros.nodes import cdr

serialization = pytest.importorskip('rclpy.serialization')


def _pose(sec: int, nanosec: int, frame: str, x: float, y: float, z: float, yaw: float):
    from geometry_msgs.msg import PoseStamped

    m = PoseStamped()
    m.header.stamp.sec, m.header.stamp.nanosec = sec, nanosec
    m.header.frame_id = frame
    p = m.pose.position
    p.x, p.y, p.z = x, y, z
    o = m.pose.orientation
    o.x, o.y, o.z, o.w = yaw_quaternion(yaw)
    return m


@pytest.mark.parametrize('frame', ['', 'w', 'world', 'mocap', 'a_frame_of_length_17'])
def test_pose_stamped_as_rclpy_serializes_it(frame):
    """Every frame length (each string length puts the doubles at another padding)."""
    m = _pose(12, 345_678_901, frame, 1.25, -3.5, 0.01, 2.0)
    raw = serialization.serialize_message(m)
    sec, nanosec, got_frame, pose = cdr.pose_stamped(raw)
    assert (sec, nanosec) == (12, 345_678_901) and got_frame == frame
    o = m.pose.orientation
    assert pose == (1.25, -3.5, 0.01, o.x, o.y, o.z, o.w)
    assert cdr.header_stamp_ns(raw) == 12 * NS + 345_678_901


def test_big_endian_data_is_read_too():
    """The encapsulation says the byte order; a big-endian writer is read the same."""
    import struct

    frame = b'world\x00'
    body = struct.pack('>iII', 3, 7, len(frame)) + frame
    body += b'\x00' * (-len(body) % 8) + struct.pack('>7d', 1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    raw = b'\x00\x00\x00\x00' + body
    assert cdr.pose_stamped(raw) == (3, 7, 'world', (1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 1.0))
    assert cdr.header_stamp_ns(raw) == 3 * NS + 7


def test_header_stamp_of_other_messages_and_a_header_itself():
    from nav_msgs.msg import Odometry
    from std_msgs.msg import Header

    h = Header()
    h.stamp.sec, h.stamp.nanosec = 7, 250
    assert cdr.header_stamp_ns(serialization.serialize_message(h)) == 7 * NS + 250
    od = Odometry()
    od.header.stamp.sec = -1          # before the epoch: sec is signed
    od.header.stamp.nanosec = 999_999_999
    assert cdr.header_stamp_ns(serialization.serialize_message(od)) == -1
    assert cdr.header_stamp_ns(b'\x00\x01') is None


def test_a_truncated_pose_is_refused():
    raw = serialization.serialize_message(_pose(1, 2, 'world', 0.0, 0.0, 0.0, math.pi))
    with pytest.raises(ValueError):
        cdr.pose_stamped(raw[:-8])
    with pytest.raises(ValueError):
        cdr.pose_stamped(raw[:14])
