"""Synthetic table-top scenes (procedural meshes, ray-cast depth views), shared by tests,
model training and benchmarks so that none of them reaches into another."""
