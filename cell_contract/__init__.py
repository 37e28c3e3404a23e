"""The ground floor of grasp_cell: what every node agrees on.

Topic names, frames, QoS, the heightmap grid convention and message <-> numpy
conversions. No node logic lives here. `grid` and `outcome` are pure Python/numpy
so ROS-free cores (the policy, the Gymnasium env) can import them without rclpy.
"""
