"""One user site: the pure dynamics model (params, couplers, dynamics) and the peer process (main).

The model modules (params, couplers, dynamics) do no I/O and read no clock; the same
functions step one site inside a peer process and all N sites at once inside the
orchestrator's reference simulator, so the two agree to the last bit.
"""
