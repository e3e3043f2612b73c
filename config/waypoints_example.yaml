# A lab path for trajectory:=waypoints, in metres in the world frame: a 1.2 m x 0.8 m
# rectangle centred on the origin, corners cut, counter-clockwise, closed at the start.
#
# This is a plain YAML data file, NOT a --params-file: ROS 2 parameters cannot hold a
# list of lists (rcl rejects the file: "Sequences cannot be key"), so the trajectory
# node has to read it as a file (a path parameter), not as parameters.
speed: 0.05    # m/s along the path
waypoints:
  - [0.6, -0.3]
  - [0.6, 0.3]
  - [0.5, 0.4]
  - [-0.5, 0.4]
  - [-0.6, 0.3]
  - [-0.6, -0.3]
  - [-0.5, -0.4]
  - [0.5, -0.4]
  - [0.6, -0.3]
