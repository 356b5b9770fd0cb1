"""Outputs: summary.json, traces on disk, figures and tables."""
