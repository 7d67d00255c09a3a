"""Clients of the graspd service: synthetic scenes, simulators, benchmarks."""
