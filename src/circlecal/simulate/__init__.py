"""Simulation: the ground-truth renderer and validation studies."""
