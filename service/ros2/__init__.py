"""ROS 2 in and out over zenoh, the way rmw_zenoh names things, without a ROS install.

- :mod:`service.ros2.rmw`: rmw_zenoh's key expressions, liveliness tokens and sample attachments, and a
  small node that publishes and subscribes CDR messages (serialised by ``rosbags``) on them.
- :mod:`service.ros2.messages`: ROS messages to and from arrays: depth images and camera info to range
  views, static transforms, grasps to ``PoseArray`` and ``MarkerArray``.
- :mod:`service.ros2.bridge`: the bridge between ROS 2 cameras and the grasp service
  (the ``graspsearch bridge`` command).
"""
