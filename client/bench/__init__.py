"""Benchmarks (``graspd bench ...``): ``cli`` dispatches, ``common`` holds what they share,
``latency`` and ``load`` measure the service; the simulated ones live in ``client.sim``."""
