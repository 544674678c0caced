"""The simulated walker: plant (eq. 12), user force, sensor and fault models, the closed loop, plots."""
