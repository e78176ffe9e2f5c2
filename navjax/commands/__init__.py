"""Subcommands of the ``navjax`` command line, one module each (argument parsing and output)."""
