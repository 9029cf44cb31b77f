"""Benchmarks as functions that measure and return plain dicts; ``service.commands`` prints them."""
