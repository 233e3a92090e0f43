"""REST API routers, one module per resource, all under :data:`API_PREFIX`."""

API_PREFIX = "/api/v1"
