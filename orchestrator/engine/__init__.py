"""The run engine: launch and supervise peer processes, the control plane over Zenoh, a run from start to result."""
