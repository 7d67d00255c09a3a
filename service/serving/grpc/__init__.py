"""The gRPC adapter: ``graspd.v1.GraspPlanner`` with the standard health and reflection services."""
