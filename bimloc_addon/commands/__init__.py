"""The batch commands, one module each (named after the command, ``-`` as ``_``): ``add_arguments(p)``
declares its options (``options.py`` builds the parser and the project file's checks from them) and
``run(args)`` — ``run(args, blender)`` for those ``cli.COMMANDS`` marks as needing Blender — reads the
inputs, calls the engine and prints one summary line. Library code lives in the engine packages, not here.
"""
