"""graspd: a stateless grasp-inference service.

Layers, each importing only from the ones above it in this list:

- ``service.core``: the domain types (``Transform``, ``GraspBatch``, gripper
  geometry, per-stage params, results, errors). numpy and scipy only.
- ``service.runtime``: ONNX model loading (onnxruntime; never torch) and the
  success calibration (ranking score -> p_success).
- ``service.pipeline``: one module per stage, and ``run.plan()``, a pure seeded
  function from a point cloud to a ``Plan``.
- ``service.serving``: settings, the transport-agnostic dataplane, auth, logs,
  metrics, the error status table, the wire conversions, and the ``rest`` and
  ``grpc`` adapters.
- ``service.scenes``: synthetic table-top scenes, shared by tests, model
  training and benchmarks (the server only uses a tiny one to warm up).
"""

__version__ = "0.1.0"
