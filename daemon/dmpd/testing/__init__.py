"""Fixtures for tests, benchmarks and the demo: nothing of the product imports this package."""
