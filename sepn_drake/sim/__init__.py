"""Simulation: the Baxter model, the Drake station, camera, sensor noise, ground truth, SE(3)."""
