"""Network: the shim (pure), the wire (keys, codec, control protocol) and the Zenoh transport."""
