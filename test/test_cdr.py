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


# ------------------------------------------------------------------ the writers
_ODD = [0.0, -0.0, 1.5, -0.25, math.nan, -math.nan, math.inf, -math.inf, 1e308, -1e308,
        5e-324, -5e-324, 2.2250738585072014e-308, 1 / 3, 12345678.9]


def _same_bytes(ours: bytes, theirs: bytes, pads: list[int]) -> None:
    """Bit for bit but in the alignment padding, which rclpy leaves uninitialised (seen:
    '1bc1' after a TwistStamped's frame_id) and the writers zero. ``serialize_message``'s
    buffer may run on past the data to its size estimate, which aligns the absent elements
    of each empty double sequence (4 bytes for the delay chain's empty effort, 8 for a
    JointState with no joints); the writers end where the data does, as DDS carries it
    and rosbags reads it (rosbags refuses the longer form: 'CDR message size mismatch')."""
    assert 0 <= len(theirs) - len(ours) <= 12, (len(ours), len(theirs))
    theirs = theirs[:len(ours)]
    assert len(pads) < 16 and all(ours[k] == 0 for k in pads)
    mask = set(pads)
    diff = [k for k in range(len(ours)) if k not in mask and ours[k] != theirs[k]]
    assert not diff, (diff, ours.hex(), theirs.hex())


def _bits(x: float) -> bytes:
    import struct
    return struct.pack('<d', x)


@pytest.mark.parametrize('nu', _ODD)
@pytest.mark.parametrize('omega', [0.0, -0.0, math.nan, -1e-300, 3.0])
def test_twist_as_rclpy_serializes_it(nu, omega):
    from geometry_msgs.msg import Twist

    m = Twist()
    m.linear.x, m.angular.z = nu, omega
    ours = cdr.TwistWriter().encode(7, 8, nu, omega)
    _same_bytes(ours, serialization.serialize_message(m), cdr.twist_layout()[2])
    back = serialization.deserialize_message(ours, Twist)
    assert _bits(back.linear.x) == _bits(nu) and _bits(back.angular.z) == _bits(omega)


@pytest.mark.parametrize('frame', ['base_link', '', 'a', 'abcd', 'frame_of_len_12'])
@pytest.mark.parametrize('sec, nanosec', [(0, 0), (-1, 999_999_999), (2**31 - 1, 1),
                                          (-2**31, 0), (1_797_921_170, 224_846_566)])
def test_twist_stamped_as_rclpy_serializes_it(frame, sec, nanosec):
    from geometry_msgs.msg import TwistStamped

    w = cdr.TwistWriter(stamped=True, frame_id=frame)
    pads = cdr.twist_stamped_layout(frame)[2]
    for nu, omega in zip(_ODD, reversed(_ODD)):
        m = TwistStamped()
        m.header.frame_id = frame
        m.header.stamp.sec, m.header.stamp.nanosec = sec, nanosec
        m.twist.linear.x, m.twist.angular.z = nu, omega
        ours = w.encode(sec, nanosec, nu, omega)
        _same_bytes(ours, serialization.serialize_message(m), pads)
        back = serialization.deserialize_message(ours, TwistStamped)
        assert (back.header.stamp.sec, back.header.stamp.nanosec) == (sec, nanosec)
        assert back.header.frame_id == frame
        assert _bits(back.twist.linear.x) == _bits(nu)
        assert _bits(back.twist.angular.z) == _bits(omega)


def test_the_delay_chain_as_rclpy_serializes_it():
    from sensor_msgs.msg import JointState

    w = cdr.DelayWriter()
    pads = cdr.joint_state_layout('', ['tau', 's'])[2]
    for k, (sec, nanosec) in enumerate([(0, 0), (-1, 999_999_999), (2**31 - 1, 5), (12, 3)]):
        vals = [_ODD[(k + i) % len(_ODD)] for i in range(4)]
        m = JointState(name=['tau', 's'], position=vals[:2], velocity=vals[2:])
        m.header.stamp.sec, m.header.stamp.nanosec = sec, nanosec
        ours = w.encode(sec, nanosec, *vals)
        _same_bytes(ours, serialization.serialize_message(m), pads)
        back = serialization.deserialize_message(ours, JointState)
        assert list(back.name) == ['tau', 's'] and list(back.effort) == []
        assert [_bits(x) for x in [*back.position, *back.velocity]] == [_bits(x) for x in vals]
        assert cdr.header_stamp_ns(ours) == sec * NS + nanosec


@pytest.mark.parametrize('names', [[], ['a'], ['tau', 's'], ['joint_1', 'j2', 'abc']])
def test_joint_state_layouts_of_other_names_have_rclpy_length_and_fields(names):
    """The delay chain's JointState (any names, no effort) is rclpy's bytes, and it reads
    back with rclpy and with rosbags (the bag tools) alike."""
    import struct

    from sensor_msgs.msg import JointState

    s, consts, pads = cdr.joint_state_layout('map', names)
    vals = [float(i) + 0.5 for i in range(2 * len(names))]
    parts = iter(consts)
    args = [next(parts), 3, 4, next(parts)]
    if names:
        args += [*vals[:len(names)], next(parts), *vals[len(names):], next(parts)]
    ours = s.pack(*args)
    m = JointState(name=names, position=vals[:len(names)], velocity=vals[len(names):])
    m.header.frame_id = 'map'
    m.header.stamp.sec, m.header.stamp.nanosec = 3, 4
    _same_bytes(ours, serialization.serialize_message(m), pads)
    assert struct.calcsize(s.format) == len(ours)
    back = serialization.deserialize_message(ours, JointState)
    assert (list(back.name), list(back.position), list(back.velocity)) == (
        names, vals[:len(names)], vals[len(names):])
    from rosbags.typesys import Stores, get_typestore
    bag = get_typestore(Stores.ROS2_JAZZY).deserialize_cdr(ours, 'sensor_msgs/msg/JointState')
    assert (list(bag.name), list(bag.position), list(bag.velocity)) == (
        names, vals[:len(names)], vals[len(names):])


def test_a_stamp_out_of_range_is_refused_not_wrapped():
    import struct

    with pytest.raises(struct.error):
        cdr.TwistWriter(stamped=True).encode(2**31, 0, 0.0, 0.0)
    with pytest.raises(struct.error):
        cdr.DelayWriter().encode(0, -1, 0.0, 0.0, 0.0, 0.0)


@pytest.mark.parametrize('frame,names,pos,vel', [
    ('', ['tau', 's'], [1.5, 2.5], [0.1, -0.2]),
    ('world', ['a'], [3.0], []),
    ('odd', ['joint_1', 'j2', 'third'], [], [4.0, 5.0, 6.0]),
])
def test_joint_state_as_rclpy_serializes_it(frame, names, pos, vel):
    """Every string length and empty sequences put the doubles at other paddings."""
    from sensor_msgs.msg import JointState

    m = JointState(name=names, position=pos, velocity=vel, effort=[9.0])
    m.header.stamp.sec, m.header.stamp.nanosec = 21, 500
    m.header.frame_id = frame
    got = cdr.joint_state(serialization.serialize_message(m))
    assert got == (21, 500, tuple(pos), tuple(vel))


def test_the_delay_writer_reads_back():
    raw = cdr.DelayWriter().encode(3, 4, 0.5, 1.5, 2.5, 3.5)
    assert cdr.joint_state(raw) == (3, 4, (0.5, 1.5), (2.5, 3.5))


def _reference(transforms: int, velocities: int, names=('leader',)):
    from geometry_msgs.msg import Transform, Twist
    from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

    m = MultiDOFJointTrajectory()
    m.header.stamp.sec, m.header.stamp.nanosec = 8, 125
    m.header.frame_id = 'world'
    m.joint_names = list(names)
    pt = MultiDOFJointTrajectoryPoint(transforms=[Transform() for _ in range(transforms)],
                                      velocities=[Twist() for _ in range(velocities)],
                                      accelerations=[Twist()])
    for k, tr in enumerate(pt.transforms):
        tr.translation.x, tr.translation.y, tr.rotation.w = 1.25 + k, -3.5, 1.0
    for v in pt.velocities:
        v.linear.x, v.linear.y, v.angular.z = 0.5, 0.75, 9.0
    pt.time_from_start.sec, pt.time_from_start.nanosec = 12, 250_000_000
    m.points = [pt, MultiDOFJointTrajectoryPoint(transforms=[Transform()])]
    return m


@pytest.mark.parametrize('names', [(), ('leader',), ('a', 'bc', 'def')])
def test_reference_point_as_rclpy_serializes_it(names):
    """The first point's first translation, linear velocity and time_from_start; None
    where it has none."""
    raw = serialization.serialize_message
    assert cdr.reference_point(raw(_reference(1, 1, names))) == (8, 125, (1.25, -3.5),
                                                                 (0.5, 0.75), 12.25)
    assert cdr.reference_point(raw(_reference(2, 0, names))) == (8, 125, (1.25, -3.5), None,
                                                                 12.25)
    assert cdr.reference_point(raw(_reference(0, 1, names)))[2:] == (None, (0.5, 0.75), 12.25)
    assert cdr.reference_point(raw(_reference(3, 2, names)))[2:] == ((1.25, -3.5), (0.5, 0.75),
                                                                     12.25)
    empty = _reference(1, 1, names)
    empty.points = []
    assert cdr.reference_point(raw(empty)) == (8, 125, None, None, 0.0)


def test_a_truncated_joint_state_or_reference_is_refused():
    from sensor_msgs.msg import JointState

    js = serialization.serialize_message(JointState(name=['tau', 's'], position=[1.0, 2.0],
                                                    velocity=[3.0, 4.0]))
    ref = serialization.serialize_message(_reference(1, 1))
    # cut inside the fields read: the velocity (before the effort count and the
    # closing padding), the first transform
    for raw, read, cuts in ((js, cdr.joint_state, (5, 14, len(js) - 16)),
                            (ref, cdr.reference_point, (5, 14, 60))):
        for cut in cuts:
            with pytest.raises(ValueError):
                read(raw[:cut])


@pytest.mark.parametrize('n', [0, 1, 2, 5])
def test_the_history_writer_writes_what_rclpy_reads(n):
    """The reference history's bytes: the message rclpy deserializes from them is the
    one built field by field, and the length is rclpy's own."""
    from geometry_msgs.msg import Transform, Twist
    from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

    pts = [(0.1 * k, -0.2 * k, 0.3, 0.4 + k, k, 1000 * k + 7) for k in range(n)]
    raw = cdr.HistoryWriter('world', ['leader']).encode(5, 7, pts)
    m = MultiDOFJointTrajectory()
    m.header.frame_id, m.joint_names = 'world', ['leader']
    m.header.stamp.sec, m.header.stamp.nanosec = 5, 7
    for x, y, vx, vy, ts, tn in pts:
        tr, v = Transform(), Twist()
        tr.translation.x, tr.translation.y, tr.rotation.w = x, y, 1.0
        v.linear.x, v.linear.y = vx, vy
        p = MultiDOFJointTrajectoryPoint(transforms=[tr], velocities=[v])
        p.time_from_start.sec, p.time_from_start.nanosec = ts, tn
        m.points.append(p)
    assert serialization.deserialize_message(raw, MultiDOFJointTrajectory) == m
    if n:
        assert len(raw) == len(serialization.serialize_message(m))
        assert cdr.reference_point(raw) == (5, 7, (0.0, 0.0), (0.3, 0.4), pytest.approx(7e-9))


def test_history_points_reads_the_writers_bytes_and_rclpys():
    """Every point with a transform, velocity 0 where it has none, time_from_start in s."""
    from geometry_msgs.msg import Transform, Twist
    from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

    pts = [(0.1 * k, -0.2 * k, 0.3, 0.4 + k, k, 250_000_000) for k in range(4)]
    sec, nanosec, got = cdr.history_points(cdr.HistoryWriter('world', ['leader']).encode(
        5, 7, pts))
    assert (sec, nanosec) == (5, 7)
    assert got == [(pytest.approx(k + 0.25), x, y, vx, vy) for x, y, vx, vy, k, _ in pts]
    m = MultiDOFJointTrajectory(joint_names=['a', 'bc'])
    m.points = [MultiDOFJointTrajectoryPoint(transforms=[Transform()] * 2, velocities=[],
                                             accelerations=[Twist()]),
                MultiDOFJointTrajectoryPoint(),                      # no transform: left out
                MultiDOFJointTrajectoryPoint(transforms=[Transform()], velocities=[Twist()])]
    m.points[0].transforms[0].translation.x = 1.5
    m.points[2].time_from_start.sec = 3
    m.points[2].velocities[0].linear.y = -2.0
    got = cdr.history_points(serialization.serialize_message(m))[2]
    assert got == [(0.0, 1.5, 0.0, 0.0, 0.0), (3.0, 0.0, 0.0, 0.0, -2.0)]
    with pytest.raises(ValueError):
        cdr.history_points(serialization.serialize_message(m)[:60])
