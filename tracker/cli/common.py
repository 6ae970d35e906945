"""What every command shares: one way to turn errors into a message and an exit code.

Exit codes, the same for every command of the project:

    0    success
    2    bad input or usage: a :class:`~tracker.errors.DataError` (the message names the file,
         line and field), an unreadable input or unwritable output, a bad option
    1    an internal error (a bug): one line; the traceback only with ``--debug``
    130  interrupted (Ctrl-C)
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

from tracker.errors import DataError

#: BLAS threads while a command runs. The tracker's matrix products are small (a window's
#: links times a few dozen features): a second OpenBLAS thread gains nothing and, spinning
#: while it waits, costs about a quarter of the CPU time of ``python -m tracker.track``
#: (measured: benchmarks/process.py). ``python -m tracker.train`` passes None (torch's pools).
BLAS_THREADS = 1


def run_command(parser: argparse.ArgumentParser, command: Callable[[argparse.Namespace], int],
                argv: list[str] | None = None, blas_threads: int | None = BLAS_THREADS) -> int:
    """Parse ``argv`` with ``parser`` (``--debug`` added) and run ``command(args)`` with at
    most ``blas_threads`` BLAS threads (None: the libraries' defaults).

    Returns the exit code of the module docstring; argparse's own usage errors exit 2.
    """
    parser.add_argument("--debug", action="store_true",
                        help="show the traceback of an internal error")
    args = parser.parse_args(argv)
    try:
        if blas_threads is None:
            return command(args)
        # threadpoolctl limits the libraries loaded when the limit is set: numpy (its
        # OpenBLAS) first, whether or not the command module imported it yet.
        import numpy  # noqa: F401
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=blas_threads, user_api="blas"):
            return command(args)
    except DataError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:          # unreadable input, unwritable output, a port in use ...
        if args.debug:
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        if args.debug:
            raise
        print(f"internal error: {type(exc).__name__}: {exc} (run again with --debug for the "
              f"traceback)", file=sys.stderr)
        return 1


def split_names(text: str | None) -> list[str] | None:
    """``"0000, 0002"`` -> ``["0000", "0002"]`` (spaces stripped, empty items dropped)."""
    if text is None:
        return None
    return [part.strip() for part in text.split(",") if part.strip()]


def sequence_names(text: str | None, available: list[str], option: str = "--seqs",
                   hint: list[str] | None = None) -> list[str] | None:
    """The sequences a ``--seqs`` option names, checked; None when the option was not given.

    Every command checks its sequence names here: comma-separated, spaces stripped, each one
    four digits or a sequence of the data (``available``,
    :func:`tracker.sequence.check_sequence_name`), none repeated, at least one. A DataError
    names the option otherwise, listing ``hint`` (default ``available``): the sequences that
    have what the command needs.
    """
    from tracker.sequence import check_sequence_name

    names = split_names(text)
    if names is None:
        return None
    if not names:
        raise DataError(f"{option} {text!r}: no sequence named")
    for name in names:
        try:
            check_sequence_name(name, available, hint)
        except DataError as exc:
            raise DataError(f"{option}: {exc}") from None
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise DataError(f"{option}: sequence {', '.join(repeated)} named twice")
    return names


def class_option(name: str) -> str:
    """The KITTI spelling of a tracked class (``--cls``, any case); DataError naming the
    tracked classes otherwise (a class the table lacks has no model and no evaluation)."""
    from tracker.classes import tracked_class

    try:
        return tracked_class(name).name
    except ValueError as exc:
        raise DataError(f"--cls: {exc}") from None
