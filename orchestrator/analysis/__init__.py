"""Pure analysis: the reference simulator, exact stability, scaling and sweeps, metrics. No processes, no sockets."""
