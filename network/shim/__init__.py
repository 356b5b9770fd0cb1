"""The netem-like shim: every message's fate as a pure function, and the receiver that applies it. No Zenoh."""
