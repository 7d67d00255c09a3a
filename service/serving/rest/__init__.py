"""The REST adapter: ``app`` (FastAPI routes) and ``schema`` (the pydantic request models)."""
