"""The shipped experiment configs (YAML, package data): ``orchestrator run three_users_avg.yaml``
finds them from any folder. Every key is documented in configs/README.md."""
