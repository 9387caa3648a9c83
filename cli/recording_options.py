"""``--image-topic`` and ``--odom-topic``: which topics of a recording given as ``--drive`` to read.

``--drive`` takes a drive folder or a robot recording (a ROS 2 bag folder, an .mcap or .db3
file, a ROS 1 .bag; ``ceilnav.formats.recording``). Apply ``recording_options`` under the
command's ``--drive`` option; the command gets ``image_topic`` and ``odom_topic`` and passes them
to ``read_drive``.

Example:
    @click.command()
    @click.option("--drive", "drive_dir")
    @recording_options
    def cmd(drive_dir, image_topic, odom_topic):
        drive = read_drive(drive_dir, image_topic=image_topic, odom_topic=odom_topic)
"""

from __future__ import annotations

import click


def recording_options(fn):
    """Decorator: add ``--image-topic`` and ``--odom-topic`` to a click command."""
    fn = click.option("--odom-topic", metavar="TOPIC",
                      help="Recording only: the nav_msgs/Odometry topic (or a tf2_msgs/TFMessage "
                           "topic with odom -> base_link); default: the only Odometry topic, "
                           "else /tf.")(fn)
    fn = click.option("--image-topic", metavar="TOPIC",
                      help="When --drive is a recording (ROS 2 bag folder, .mcap, .db3, ROS 1 "
                           ".bag): the sensor_msgs/Image or CompressedImage topic; default: the "
                           "only one.")(fn)
    return fn
