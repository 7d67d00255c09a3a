"""Clients of the graspd service: the client library (``graspd_client``, ``planning``), the
``graspd`` CLI, a loopback server for tests and benches, benchmarks (``bench``) and the
PyBullet Baxter cell (``sim``)."""
