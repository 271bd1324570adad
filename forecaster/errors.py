"""The one exception type that user-facing code raises for bad input, and its notes.

Every ``main(argv)`` catches :class:`ForecasterError` and prints its message as a
single line on stderr with a non-zero exit, so users never see a traceback for a
mistake of theirs (a missing file, a bad option, a malformed data file). Library code
that carries on but has something to tell (files it skipped) warns with
:class:`ForecasterNote`; under :func:`run_guarded` such a note is one ``note:`` line in our
words, never a Python warning with a source path.
"""

from __future__ import annotations

import sys
import warnings
from collections.abc import Callable


class ForecasterError(Exception):
    """A user-facing error: its message is complete and printed as is."""


class ForecasterNote(UserWarning):
    """A user-facing note (work goes on): its message is complete and printed as is."""


def note(message: str) -> None:
    """Tell the user something without stopping (a ``note:`` line under :func:`run_guarded`)."""
    warnings.warn(message, ForecasterNote, stacklevel=2)


def run_guarded(prog: str, body: Callable[[], int]) -> int:
    """Run a subcommand body; turn user errors into one stderr line and exit code 1.

    Notes (:class:`ForecasterNote`) raised meanwhile are printed as ``prog: note: ...``.

    Args:
        prog: the command's name as the user typed it, e.g. ``"forecaster evaluate"``.
        body: the work; returns the exit code.
    """
    with warnings.catch_warnings():
        shown = warnings.showwarning

        def show(message, category, filename, lineno, file=None, line=None):
            if issubclass(category, ForecasterNote):
                print(f"{prog}: note: {message}", file=sys.stderr, flush=True)
            else:
                shown(message, category, filename, lineno, file, line)

        warnings.showwarning = show
        warnings.simplefilter("always", ForecasterNote)
        try:
            return body()
        except ForecasterError as error:
            print(f"{prog}: error: {error}", file=sys.stderr)
            return 1
        except KeyboardInterrupt:
            print(f"{prog}: interrupted", file=sys.stderr)
            return 130
