"""The model of one user site: parameters, coupler laws, one Euler step. Pure: no I/O, no clock.

The same functions step one site inside a peer process (Python floats) and all N sites at
once inside the orchestrator's reference simulator (numpy arrays of shape (N,)), so the
two agree to the last bit.
"""
