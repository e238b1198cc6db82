"""What every role's `cli.py` shares: exit codes, flags whose defaults and choices come from the configs.

Each role package has a `cli.py` with `register(commands, bench)`: it adds its subcommands to `commands`
and its benchmark targets to `bench` (both argparse sub-parser groups). The application assembles them.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

from toolgen_common import TASKS

EXIT_OK = 0
EXIT_FAILURE = 1  # the command ran and failed: a diverged simulation, a timeout, an infeasible plan
EXIT_BAD_INPUT = 2  # a missing file, a malformed cloud, an unknown name, an out-of-range option
EXIT_ERROR_ANSWER = 3  # a service answered with an error code


def exit_code_for(exc: BaseException) -> int:
    """Bad input (ValueError, a missing file) is 2; every other failure is 1."""
    return EXIT_BAD_INPUT if isinstance(exc, ValueError | FileNotFoundError) else EXIT_FAILURE


def report_failure(command: str, exc: BaseException) -> int:
    print(f"toolgen {command}: {exc}", file=sys.stderr)
    return exit_code_for(exc)


def config_default(config_cls, name: str):
    """The default of dataclass field `name` of `config_cls` (so a flag never repeats it)."""
    for f in dataclasses.fields(config_cls):
        if f.name == name:
            if f.default is not dataclasses.MISSING:
                return f.default
            if f.default_factory is not dataclasses.MISSING:
                return f.default_factory()
            raise ValueError(f"{config_cls.__name__}.{name} has no default")
    raise ValueError(f"{config_cls.__name__} has no field {name!r}")


def add_task_argument(parser: argparse.ArgumentParser, *, required: bool = True, help: str = "the dough task") -> None:
    parser.add_argument("--task", required=required, choices=TASKS, help=help)


def add_benchmark(bench, name: str, help: str, run) -> argparse.ArgumentParser:
    """A `toolgen bench NAME` target: `run(args)` returns a dict, printed as JSON (one line with --json).
    Returns the parser so the role can add its own options."""
    parser = bench.add_parser(name, help=help)
    parser.add_argument("--json", action="store_true", help="one-line JSON (default: indented)")

    def command(args) -> int:
        import json

        print(json.dumps(run(args), indent=None if args.json else 2))
        return EXIT_OK

    parser.set_defaults(func=command)
    return parser
