"""Everything between the network and ``plan()``: settings, the dataplane (readiness,
admission, deadlines), auth, logs, metrics, the status table, the wire conversions,
and the ``rest`` (FastAPI) and ``grpc`` adapters."""
