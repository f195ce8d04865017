"""salsa workers: the Python side of salsa (bag generator for tests and demos; model backends
and zenoh workers in later releases)."""

__version__ = "0.1.0"
