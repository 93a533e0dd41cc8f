"""The ``hil`` commands, one module each (``hil.cli`` imports the one that runs).

Every module offers ``HELP`` (its line in ``hil --help``), ``add_arguments(parser)`` and
``run(args) -> int`` (the exit status); :mod:`hil.commands.common` holds what they share.
"""
