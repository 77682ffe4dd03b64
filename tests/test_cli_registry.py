"""The command registry: ``hfvctl --help`` lists every command without importing one, a
command line imports only the command it names, and the names the parser offers before
the library is imported are the library's own."""

from __future__ import annotations

import subprocess
import sys

from hfvctl.cli.commands import COMMANDS, module
from hfvctl.cli.main import _parser
from hfvctl.cli.options import BACKEND_NAMES, CASE_NAMES, PRESET_NAMES


def test_the_parsers_names_are_the_librarys():
    from hfvctl.blocks.actuators import ACTUATOR_CASES
    from hfvctl.blocks.controllers import PRESETS
    from hfvctl.sim.scenarios import BACKENDS

    assert PRESET_NAMES == tuple(PRESETS)
    assert CASE_NAMES == tuple(ACTUATOR_CASES)
    assert BACKEND_NAMES == tuple(BACKENDS)


def test_every_registered_command_has_its_module_and_the_help_line_it_registers():
    full = _parser(full=True)
    sub = next(a for a in full._actions if a.dest == "command")
    assert list(sub.choices) == list(COMMANDS)
    helps = {a.dest: a.help for a in sub._choices_actions}
    assert helps == COMMANDS
    for name in COMMANDS:
        assert callable(module(name).add_parser)


def test_help_and_an_argument_error_import_no_library():
    code = ("import sys\n"
            "from hfvctl.cli.main import main\n"
            "codes = [main(['--help']), main(['simulate', '--t-final', 'abc', '--out', 'x'])]\n"
            "heavy = [m for m in ('control', 'casadi', 'scipy', 'hfvctl.sim.scenarios',"
            " 'hfvctl.cli.commands.campaign') if m in sys.modules]\n"
            "print(codes, heavy)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.stdout.strip().splitlines()[-1] == "[0, 2] []", out.stdout + out.stderr
    assert "--t-final: not a number: 'abc'" in out.stderr
