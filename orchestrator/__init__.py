"""Orchestrator: configs, analysis (pure), the run engine, reports, and the command line."""
