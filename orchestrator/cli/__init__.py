"""One module per `orchestrator` subcommand, each with ``command(args) -> int``: the thin imperative shell."""
