"""Simulation: models of the world around the numerical layers (operating-system scheduling, ...)."""
