"""Stable-Baselines3 DQN / DDPG and the cell's DQN on the GraspCell-v0 env."""
