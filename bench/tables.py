"""README blocks made from committed results: put, check, print, and the shared command.

A table module (``seed_table``, ``predictor_table``, ``service_table``, ``cycle_table``, and
the CLI's ``prediction_table`` and ``groups_table``) gives its results path, README markers and a
``render(results)``; :func:`table_command` is its ``main``. Without ``--render``, ``--check``
or ``--print`` it runs the module's ``run(args)`` (when it has one) and writes the results
document, then puts the rendered block into the README between the markers; ``--render`` only
renders, ``--check`` compares (exit 1 when they differ), ``--print`` prints.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path

__all__ = [
    "README_PATH",
    "load_json",
    "readme_block",
    "table_command",
    "update_readme",
    "write_json",
]

README_PATH = Path("README.md")
"""The README, relative to the repository root (run the table commands from there)."""


def load_json(path: Path) -> dict:
    """The results document at ``path``."""
    return json.loads(Path(path).read_text())


def write_json(results: dict, path: Path) -> None:
    """Write a results document (sorted keys, one-space indent)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(results, indent=1, sort_keys=True) + "\n")


def update_readme(
    block: str, *, readme: Path = README_PATH, check: bool = False, markers: tuple[str, str]
) -> bool:
    """Put ``block`` between the README's ``markers``; with ``check`` only compare.

    Returns True when the README already held exactly ``block``.

    Raises
    ------
    ValueError
        If the README lacks the markers.
    """
    text = readme.read_text()
    begin, end = markers
    if begin not in text or end not in text:
        raise ValueError(f"{readme}: the markers {begin!r} ... {end!r} are missing")
    head, rest = text.split(begin, 1)
    current, tail = rest.split(end, 1)
    wanted = f"\n{block}\n"
    if current == wanted:
        return True
    if not check:
        readme.write_text(head + begin + wanted + end + tail)
    return False


def readme_block(
    block: str, args: argparse.Namespace, *, what: str, markers: tuple[str, str]
) -> int:
    """The ``--print`` / ``--check`` / render step of a README table command; exit status.

    ``args`` has ``print``, ``check``, ``readme`` and ``results``; ``what`` names the block in
    the messages.
    """
    if args.print:
        print(block)
        return 0
    same = update_readme(block, readme=args.readme, check=args.check, markers=markers)
    if args.check:
        print(f"{args.readme}: {what} {'match' if same else 'differ from'} {args.results}")
        return 0 if same else 1
    print(f"{args.readme}: {what} {'unchanged' if same else 'rewritten'}", file=sys.stderr)
    return 0


def table_command(
    argv: list[str] | None,
    *,
    description: str,
    results_path: Path,
    markers: tuple[str, str],
    what: str,
    render: Callable[[dict], str],
    run: Callable[[argparse.Namespace], dict] | None = None,
    configure: Callable[[argparse.ArgumentParser], None] | None = None,
    write: Callable[[dict, Path], None] = write_json,
    load: Callable[[Path], dict] = load_json,
) -> int:
    """Parse ``argv``; run and write the results (if ``run``); render, check or print; exit status.

    ``configure`` adds the module's own options; a ``run`` interrupted by Ctrl-C or SIGTERM
    exits 130, naming ``--work`` (where the module has it) to resume from.
    """
    parser = argparse.ArgumentParser(description=description)
    if configure is not None:
        configure(parser)
    parser.add_argument("--results", type=Path, default=results_path)
    parser.add_argument("--readme", type=Path, default=README_PATH)
    mode = parser.add_mutually_exclusive_group(required=run is None)
    mode.add_argument("--render", action="store_true", help=f"README {what} from --results only")
    mode.add_argument("--check", action="store_true", help=f"exit 1 if the README's {what} differ")
    mode.add_argument("--print", action="store_true", help=f"print the {what} from --results")
    args = parser.parse_args(argv)
    if run is not None and not (args.render or args.check or args.print):
        try:
            results = run(args)
        except KeyboardInterrupt:
            where = f" from {args.work}" if getattr(args, "work", None) is not None else ""
            print(f"interrupted; rerun the same command to resume{where}", file=sys.stderr)
            return 130
        write(results, args.results)
        print(f"written: {args.results}", file=sys.stderr)
    return readme_block(render(load(args.results)), args, what=what, markers=markers)
