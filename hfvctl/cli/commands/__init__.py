"""One module per command (as pip's ``commands`` package is organised): each has
``add_parser(sub)`` and its ``cmd_*`` function, and imports :mod:`hfvctl.cli.options`,
never :mod:`hfvctl.cli.main`.

:data:`COMMANDS` is the registry :mod:`hfvctl.cli.main` reads: ``hfvctl --help`` lists
the commands from it without importing any, and a command line imports only the module
of the command it names.
"""

#: name -> one line of help, in the order ``hfvctl --help`` lists them.
COMMANDS = {
    "trim": "trim at a flight condition",
    "linearize": "linearise at trim: modes and zeros",
    "filters": "reference filter analysis",
    "figure": "draw a figure",
    "preset": "print a preset as a preset file (TOML)",
    "stability": "local stability and loop margins at trim",
    "simulate": "one closed-loop run",
    "campaign": "Monte Carlo robustness campaign",
    "compare": "3 cases × AATC/CATC",
    "reproduce": "everything the paper shows",
    "worstcase": "worst-case search over the uncertainty box",
    "tune": "tune a preset (or your factory's keyword arguments) against requirements over "
            "many models",
    "export": "a controller and its reference filters as C code at a fixed rate, compiled "
              "and checked",
}


def module(name: str):
    """The module of command ``name``."""
    import importlib

    return importlib.import_module(f"hfvctl.cli.commands.{name}")
