"""What every command line of regnet and datagen shares: one-line errors.

Bad input ends a command with exit status 2 and ONE line on stderr,
``prog: error: what is wrong``, never a usage block or a traceback
(``--verbose`` adds the traceback). Use it as::

    from regnet.cli import ArgumentParser, run

    def main(argv=None) -> int:
        p = ArgumentParser(prog="python -m regnet.thing", description="...")
        p.add_argument("--n", type=int, default=1)
        return run(p, argv, lambda args: body(args, p))

where ``body`` returns the exit status and raises :class:`~regnet.cloud_io.InputError`
(or :class:`~regnet.checkpoint.CheckpointError`, or calls ``p.error(msg)``) for bad input.
"""

from __future__ import annotations

import argparse
import sys
import traceback
from typing import Callable, NoReturn, Sequence

from .cloud_io import InputError


class ArgumentParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` whose :meth:`error` raises :class:`InputError` (turned into
    ``prog: error: message`` and exit 2 by :func:`run`) instead of printing the usage block."""

    def error(self, message: str) -> NoReturn:
        raise InputError(message)


def add_verbose(p: argparse.ArgumentParser) -> None:
    """Adds ``--verbose`` (a traceback after the one-line error), unless the parser has it."""
    if "--verbose" not in p._option_string_actions:  # noqa: SLF001 - argparse has no public lookup
        p.add_argument("--verbose", action="store_true", help="print a traceback after an error")


def one_line(e: BaseException) -> str:
    """The first non-empty line of ``str(e)`` (the exception's name if it has no message)."""
    lines = [s for s in str(e).strip().splitlines() if s.strip()]
    return lines[0] if lines else type(e).__name__


def fail(prog: str, e: BaseException, verbose: bool = False) -> int:
    """Prints ``prog: error: <first line of e>`` on stderr (and the traceback when verbose); returns 2."""
    if verbose:
        traceback.print_exception(e, file=sys.stderr)
    print(f"{prog}: error: {one_line(e)}", file=sys.stderr, flush=True)
    return 2


def run(p: argparse.ArgumentParser, argv: Sequence[str] | None, body: Callable[[argparse.Namespace], int],
        errors: tuple[type[BaseException], ...] = ()) -> int:
    """Parses ``argv`` with ``p`` and returns ``body(args)``; bad input of the command line, an
    :class:`InputError`, a ``CheckpointError`` or one of ``errors`` becomes one stderr line and 2."""
    from .checkpoint import CheckpointError

    add_verbose(p)
    caught = (InputError, CheckpointError, *errors)
    argv = list(sys.argv[1:] if argv is None else argv)
    verbose = "--verbose" in argv
    try:
        args = p.parse_args(argv)
        return int(body(args))
    except caught as e:
        return fail(p.prog, e, verbose)
