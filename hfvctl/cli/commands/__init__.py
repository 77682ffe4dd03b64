"""One module per CLI command that has grown its own options (as pip's ``commands``
package does); each has ``add_parser(sub)`` and its ``cmd_*`` function. The older
commands still live in :mod:`hfvctl.cli.main`. Commands import :mod:`hfvctl.cli.options`,
never :mod:`hfvctl.cli.main`."""
