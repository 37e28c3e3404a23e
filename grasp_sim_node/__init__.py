"""The simulated cell: PyBullet scene, Franka Panda arm, primitives and RGB-D camera.

Everything except node.py is ROS-free, so the Gymnasium env and tests use it directly.
"""
