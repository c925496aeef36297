"""ROS 2 over DDS without a ROS install: the pose sink (dds), its messages (msgs), their type
hashes (typehash), an `ros2 topic echo` stand-in (echo) and the fleet example (fleet)."""
