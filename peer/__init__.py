"""One user site: the pure model (peer.model) and the peer process around it (peer.process).

peer.model does no I/O and reads no clock; the process adds the clock (realtime or
lockstep) and the transport. Imports point one way: peer -> network, never orchestrator.
"""
