"""Planar car poses from the message kinds a recording carries them in, ROS-free.

``PoseSource`` turns the messages of one pose topic into (x, y, yaw, stamp_ns) in the map frame:

- geometry_msgs/PoseStamped and PoseWithCovarianceStamped (a localiser's output, AMCL's
  ``/amcl_pose``), and nav_msgs/Odometry (``/odom``, or a localiser's odometry): the pose as
  published, in the message's own frame.
- tf2_msgs/TFMessage (``/tf``, with ``/tf_static`` where the bag has it): the transform from
  ``map_frame`` to ``base_frame`` composed along the tree, for example map -> odom (a localiser,
  a few Hz) and odom -> base_link (wheel odometry, fast), as ``tf2`` would chain them. A pose is
  emitted whenever an edge on that chain changes, stamped with that edge's stamp, once every
  edge of the chain has been seen; the other edges are taken at their latest value, which is
  what a listener asking for the latest transform gets.

Roll and pitch are dropped: the car drives on a flat floor.
Any other message type is refused by name (``PoseSourceError``).
"""
import math

from monet_ros import topics

POSE_STAMPED = 'geometry_msgs/msg/PoseStamped'
POSE_WITH_COVARIANCE_STAMPED = 'geometry_msgs/msg/PoseWithCovarianceStamped'
ODOMETRY = 'nav_msgs/msg/Odometry'
TF_MESSAGE = 'tf2_msgs/msg/TFMessage'
POSE_TYPES = (POSE_STAMPED, POSE_WITH_COVARIANCE_STAMPED, ODOMETRY, TF_MESSAGE)
STATIC_TF_TOPIC = topics.TF_STATIC
_NS = 1_000_000_000


class PoseSourceError(ValueError):
    """A pose topic of a type that carries no pose, or a TF tree without the asked-for chain."""


def _stamp_ns(stamp):
    return int(stamp.sec) * _NS + int(stamp.nanosec)


def yaw_of(q):
    """Return the yaw (rad) of a quaternion with fields x, y, z, w (tilt ignored)."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def compose(a, b):
    """Return the planar transform a * b, each (x, y, yaw): b expressed in a's parent frame."""
    ax, ay, ayaw = a
    bx, by, byaw = b
    c, s = math.cos(ayaw), math.sin(ayaw)
    yaw = math.atan2(math.sin(ayaw + byaw), math.cos(ayaw + byaw))
    return (ax + c * bx - s * by, ay + s * bx + c * by, yaw)


def _pose_of(pose):
    """Return (x, y, yaw) of a geometry_msgs/Pose."""
    return float(pose.position.x), float(pose.position.y), yaw_of(pose.orientation)


def _strip(frame):
    # tf2 ignores a leading slash in frame ids (ROS 1 habit some drivers keep).
    return str(frame).lstrip('/')


class PoseSource:
    """Poses from one pose topic of ``msgtype`` (one of POSE_TYPES)."""

    def __init__(self, msgtype, *, map_frame='map', base_frame='base_link', topic=''):
        if msgtype not in POSE_TYPES:
            kinds = ', '.join(t.rsplit('/', 1)[-1] for t in POSE_TYPES)
            raise PoseSourceError(f'pose topic {topic or "?"} is {msgtype}, which carries no '
                                  f'pose: use a topic of {kinds}')
        self.msgtype = msgtype
        self.topic = topic
        self.map_frame = _strip(map_frame)
        self.base_frame = _strip(base_frame)
        # child -> (parent, (x, y, yaw), stamp_ns); static edges live beside dynamic ones, as
        # in a tf2 buffer, and a dynamic edge replaces a static one of the same child.
        self._edges = {}
        self.frames_seen = set()

    @property
    def is_tf(self):
        """Whether the topic is a TF stream (then /tf_static should be fed too)."""
        return self.msgtype == TF_MESSAGE

    def poses(self, msg, *, static=False):
        """Return the list of (x, y, yaw, stamp_ns) this message gives (often one, or none)."""
        if self.msgtype == POSE_STAMPED:
            return [(*_pose_of(msg.pose), _stamp_ns(msg.header.stamp))]
        if self.msgtype in (POSE_WITH_COVARIANCE_STAMPED, ODOMETRY):
            # Both hold a PoseWithCovariance: the pose is one level further down.
            return [(*_pose_of(msg.pose.pose), _stamp_ns(msg.header.stamp))]
        out = []
        for tf in msg.transforms:
            parent, child = _strip(tf.header.frame_id), _strip(tf.child_frame_id)
            t, r = tf.transform.translation, tf.transform.rotation
            self._edges[child] = (parent, (float(t.x), float(t.y), yaw_of(r)),
                                  _stamp_ns(tf.header.stamp))
            self.frames_seen.update((parent, child))
            if not static and self._on_chain(child):
                pose = self._chain()
                if pose is not None:
                    out.append((*pose, _stamp_ns(tf.header.stamp)))
        return out

    def _on_chain(self, child):
        frame, hops = self.base_frame, 0
        while frame in self._edges and hops < 64:
            if frame == child:
                return True
            frame = self._edges[frame][0]
            hops += 1
        return False

    def _chain(self):
        """Return map_frame -> base_frame as (x, y, yaw), or None while a link is missing."""
        pose, frame, hops = (0.0, 0.0, 0.0), self.base_frame, 0
        while frame != self.map_frame:
            if frame not in self._edges or hops >= 64:
                return None
            parent, edge, _ = self._edges[frame]
            pose = compose(edge, pose)
            frame, hops = parent, hops + 1
        return pose

    def missing_chain(self):
        """Return a one-line reason why no map -> base pose could be composed (TF only)."""
        have = ', '.join(sorted(self.frames_seen)) or 'none'
        return (f'{self.topic or "the TF topic"} has no transform chain {self.map_frame} -> '
                f'{self.base_frame} (frames seen: {have}); set the frame options '
                '(topics.map_frame, topics.base_frame)')
