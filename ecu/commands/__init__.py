"""The ``ecu`` commands, one module each (``ecu.cli`` imports the one that runs).

Every module offers ``HELP`` (its line in ``ecu --help``), ``add_arguments(parser)`` and
``run(args) -> int`` (the exit status); :mod:`ecu.commands.common` holds what they share.
"""
