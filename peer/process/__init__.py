"""The peer process: one user site as its own OS process, its clock and its Zenoh session."""
