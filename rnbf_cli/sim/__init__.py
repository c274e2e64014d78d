"""The closed loop from a mesh: scenarios, scenes, the simulated world, trials and their report."""
