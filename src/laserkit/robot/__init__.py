"""Robots: DH chains, forward and inverse kinematics, arm and gripper models, hand-eye."""
