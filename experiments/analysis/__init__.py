"""Reproducible analysis scripts."""
