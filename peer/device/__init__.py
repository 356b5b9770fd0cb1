"""Haptic devices in the loop: the driver interface and the drivers (peer.device.driver), the safety
layer every driver runs under (peer.device.safety). The only place device I/O happens."""
