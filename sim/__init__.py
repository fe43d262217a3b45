"""Simulation: trajectories, disturbances, sensors, batch closed-loop runner, benchmarks."""
