"""odom -> base_link on /tf from the odometry, as diff_drive_controller's ``enable_odom_tf`` publishes it.

:class:`OdomTfBroadcaster` holds one ``geometry_msgs/TransformStamped`` (frame ``odom``,
child ``base_link``, each with the node's ``frame_prefix``) inside a ``tf2_msgs/TFMessage``
and publishes it on ``/tf`` (absolute, :data:`~walkassist_ros.nodes.topics.TF_QOS` as
tf2_ros's TransformBroadcaster) with every odom message: the same stamp, the translation
= the odom position [m] (z from the terrain map), the rotation = the odom orientation (yaw
about z). The message is filled in place, as the controller's 200 Hz outputs are.

tf2_msgs is not on PyPI: a robot PC has ROS's, the virtual environment of scripts/env.sh
builds it from the wheels (scripts/interfaces/). Without it :func:`make_odom_tf` returns
None and the reason, so that a node goes on without /tf (its diagnostics say why).
"""

from __future__ import annotations

from typing import Any

from nav_msgs.msg import Odometry
from rclpy.node import Node

from walkassist_ros.nodes import topics

__all__ = ['OdomTfBroadcaster', 'make_odom_tf']


class OdomTfBroadcaster:
    """Publishes ``frame -> child`` on /tf from nav_msgs/Odometry messages (see the module docstring)."""

    def __init__(self, node: Node, frame: str, child: str) -> None:
        """Create the /tf publisher of ``node`` for the transform ``frame`` -> ``child`` (frame ids)."""
        from geometry_msgs.msg import TransformStamped
        from tf2_msgs.msg import TFMessage

        self._pub = node.create_publisher(TFMessage, topics.TF, topics.TF_QOS)
        self._transform = TransformStamped()
        self._transform.header.frame_id = frame
        self._transform.child_frame_id = child
        self._msg = TFMessage(transforms=[self._transform])
        #: Transforms published.
        self.published = 0

    @property
    def frames(self) -> tuple[str, str]:
        """(parent, child) frame ids."""
        return self._transform.header.frame_id, self._transform.child_frame_id

    def publish(self, odom: Odometry) -> None:
        """Publish the transform of ``odom``'s pose [m, quaternion] with ``odom``'s stamp."""
        tf = self._transform
        tf.header.stamp = odom.header.stamp
        p, q = odom.pose.pose.position, odom.pose.pose.orientation
        t, r = tf.transform.translation, tf.transform.rotation
        t.x, t.y, t.z = p.x, p.y, p.z
        r.x, r.y, r.z, r.w = q.x, q.y, q.z, q.w
        self._msg.transforms = [tf]
        self._pub.publish(self._msg)
        self.published += 1


def make_odom_tf(node: Node, frame: str, child: str) -> tuple[OdomTfBroadcaster | None, str]:
    """An :class:`OdomTfBroadcaster`, or (None, why) when tf2_msgs cannot be imported."""
    try:
        broadcaster: Any = OdomTfBroadcaster(node, frame, child)
    except ImportError as err:
        return None, (f'no /tf: tf2_msgs is not importable ({err}); source ROS 2, or let scripts/env.sh build it '
                      f'into the virtual environment')
    return broadcaster, f'{frame} -> {child} on {topics.TF}'
