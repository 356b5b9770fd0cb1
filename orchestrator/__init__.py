"""Orchestrator: configs, launching peers, collecting traces, the reference simulator, metrics, stability, the CLI."""
