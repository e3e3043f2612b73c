"""rclpy nodes: thin glue between ROS messages and :mod:`formation_ros.core`."""
