"""Validated configuration models for scenario files, one module per section."""
