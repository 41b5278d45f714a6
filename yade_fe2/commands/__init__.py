"""Subcommands of the ``yade-fe2`` command line, one module each (see :mod:`yade_fe2.cli`)."""
