"""Generated protobuf / gRPC modules for ``proto/graspd/v1/graspd.proto``.

Do not edit ``graspd_pb2*.py`` by hand: run ``make proto`` (``python -m service.proto.generate``).
"""
