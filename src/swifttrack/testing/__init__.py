"""Helpers for the tests and the benchmarks that need real services (PostgreSQL, MLflow)."""
