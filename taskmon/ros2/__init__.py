"""ROS 2 over DDS without rclpy: message types, the live monitoring node and the trial replayer.

Needs the optional ``ros2`` extra (``cyclonedds``; ``rosbags`` for bags). See docs/ros2.md.

- :mod:`taskmon.ros2.msgs`: ROS 2 message types as Cyclone DDS IDL structs;
- :mod:`taskmon.ros2.dds`: participants, QoS, the loopback configuration;
- :mod:`taskmon.ros2.live`: ``taskmon live`` (topics -> monitor -> diagnostics, verdicts, reports);
- :mod:`taskmon.ros2.replay`: ``taskmon replay`` (a trial or bag published at recorded speed);
- :mod:`taskmon.ros2.follow`: a behaviour-tree guard following another process's ``/taskmon/verdict``.
"""
