"""Baselines a user would pick instead of a neural SDF."""
