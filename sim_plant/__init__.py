"""Simulated drop-test rig: physics, integrators, sensor and valve models, and the CAN plant node."""
