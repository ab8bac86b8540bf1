"""Robotiq 2F gripper: register mapping, the URCap socket client and an emulator speaking the same protocol."""
