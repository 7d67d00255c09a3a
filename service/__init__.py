"""graspd: a stateless grasp-inference service.

The pipeline (``service.pipeline.plan``) is a plain function over numpy arrays;
``service.rest`` and ``service.grpc_server`` are thin transports in front of it.
Nothing in this package imports torch: learned models run with onnxruntime.
"""

__version__ = "0.1.0"
