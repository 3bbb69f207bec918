"""Shared helpers for the test suite (importable as ``_helpers`` because tests/ has a conftest)."""
