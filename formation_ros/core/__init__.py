"""ROS-free core of formation_ros: the paper's observers, controllers, delay and robot model.

Nothing in this package imports rclpy or any message package; every node and the offline
simulation call the same functions, so an offline result predicts a result over DDS.
Equation numbers in docstrings are those of Hirata-Acosta et al., Appl. Sci. 11(12):5639, 2021,
with the signs that the paper's text lost restored in each equation's docstring.
"""
