"""haptic_coop: networked haptic cooperation over Eclipse Zenoh.

The repository's root is this package: its folders install as ``haptic_coop.peer`` (one
user site: the pure model and the peer process), ``haptic_coop.network`` (the netem-like
shim, the wire, the Zenoh transport), ``haptic_coop.orchestrator`` (configs, analysis, the
run engine, reports, the command line) and ``haptic_coop.configs`` (the shipped configs).
"""
