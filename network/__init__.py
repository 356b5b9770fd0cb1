"""Network: Zenoh sessions and keys, the msgpack codec, and the netem-like shim."""
