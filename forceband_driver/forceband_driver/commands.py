"""The driver subcommands of the `forceband` CLI."""


def register(subparsers):
    """Adds the driver subcommands."""
