"""HTTP: the FastAPI app, its routes, dependencies, request/response bodies and the errors → HTTP mapping."""
