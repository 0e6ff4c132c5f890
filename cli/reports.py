"""The JSON reports of the evaluation commands (``predict-eval``, ``groups-eval``).

Each such command module has ``NAME``, ``configure(parser)`` and ``evaluate_report(args)``;
:func:`report_for` runs one from an argument list without printing (the README table
commands use it), :func:`emit` prints a report as the command does.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from types import ModuleType
from typing import Any

__all__ = ["emit", "report_for"]


def report_for(command: ModuleType, argv: list[str]) -> dict[str, Any]:
    """The report of ``sinav <command> ARGV --json``, as a dict (nothing printed)."""
    parser = argparse.ArgumentParser(prog=f"sinav {command.NAME}")
    command.configure(parser)
    report: dict[str, Any] = command.evaluate_report(parser.parse_args(argv))
    return report


def emit(report: dict[str, Any], *, as_json: bool, table: Callable[[dict[str, Any]], None]) -> int:
    """Print ``report`` as JSON or as the command's table; exit status 0."""
    if as_json:
        print(json.dumps(report, indent=2))
    else:
        table(report)
    return 0
