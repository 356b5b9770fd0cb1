"""The Python API behind ``import haptic_coop``: configs, simulate, run, stability, sweep, their results.

The command line (orchestrator.cli) is this API plus argument parsing and printing: a
command's ``--json`` is the ``summary`` of the result the API returns for the same config.
Each module is imported only when one of its names is used (``haptic_coop.__getattr__``).
"""
