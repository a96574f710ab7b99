"""Shared entry point of the module CLIs (``python -m transplant.export`` and others).

One function sets up logging (stderr and an optional ``--log`` file, the way
the ``transplant`` console script does) and maps the package's error types
to exit codes: a ``ValueError`` (bad input) exits with 2, a
``RuntimeError`` (the computation failed) with 3, an ``OSError`` (a file
that cannot be read or written: a full disk, permissions) with 4.
"""

from __future__ import annotations

import argparse
import errno
import logging
import os
import sys
import time
from pathlib import Path
from typing import Callable

log = logging.getLogger("transplant")


def add_common_arguments(ap: argparse.ArgumentParser) -> None:
    """Add ``--log`` and ``--verbose`` to a module CLI's parser."""
    ap.add_argument("--log", help="also write the log to this file")
    ap.add_argument("-v", "--verbose", action="store_true", help="debug logging")


def configure_logging(log_path: str | None, verbose: bool) -> None:
    """Log to stderr and, when ``log_path`` is given, to that file (replacing earlier handlers)."""
    fmt = logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s")
    handlers: list[logging.Handler] = [logging.StreamHandler(sys.stderr)]
    if log_path:
        Path(log_path).parent.mkdir(parents=True, exist_ok=True)
        if os.path.islink(log_path):  # a link planted where the log goes is replaced, not written through
            os.unlink(log_path)
        handlers.append(logging.FileHandler(log_path, mode="w"))
    for h in list(log.handlers):
        log.removeHandler(h)
        h.close()
    for h in handlers:
        h.setFormatter(fmt)
        log.addHandler(h)
    log.setLevel(logging.DEBUG if verbose else logging.INFO)


def call(name: str, func: Callable[[argparse.Namespace], None], args: argparse.Namespace) -> int:
    """Call ``func(args)`` and map its errors to exit codes.

    2: a ``ValueError`` (bad input); 3: a ``RuntimeError`` (the computation
    failed); 4: an ``OSError`` (an input could not be read or an output not
    written: disk full, permissions), printed as one line that names the
    file and the fix.
    """
    from .io import OutputError, output_error

    t = time.perf_counter()
    try:
        func(args)
    except ValueError as exc:
        log.error("transplant %s: error: %s", name, exc)
        return 2
    except RuntimeError as exc:
        log.error("transplant %s: failed: %s", name, exc)
        return 3
    except OutputError as exc:
        log.error("transplant %s: %s", name, exc.strerror)
        return 4
    except OSError as exc:
        if exc.errno in (errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)):
            log.error("transplant %s: %s", name, output_error(exc.filename or "an output", exc).strerror)
        else:
            log.error("transplant %s: %s: %s; check that it exists and is readable (or writable), then rerun",
                      name, exc.filename or "a file", exc.strerror or exc)
        return 4
    log.info("%s done in %.2f s", name, time.perf_counter() - t)
    return 0


def run(name: str, ap: argparse.ArgumentParser, func: Callable[[argparse.Namespace], None], argv: list[str] | None = None) -> int:
    """Parse ``argv``, configure logging and call ``func(args)``.

    Parameters
    ----------
    name : str
        Name used in the error line, e.g. ``'export'``.
    ap : argparse.ArgumentParser
        A parser that went through :func:`add_common_arguments`.
    func : callable
        Called with the parsed arguments.
    argv : list of str, optional
        Arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        0 on success, 2 on a ``ValueError``, 3 on a ``RuntimeError``.
    """
    args = ap.parse_args(argv)
    configure_logging(args.log, args.verbose)
    return call(name, func, args)
