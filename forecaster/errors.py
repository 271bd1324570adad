"""The one exception type that user-facing code raises for bad input.

Every ``main(argv)`` catches :class:`ForecasterError` and prints its message as a
single line on stderr with a non-zero exit, so users never see a traceback for a
mistake of theirs (a missing file, a bad option, a malformed data file).
"""

from __future__ import annotations

import sys
from collections.abc import Callable


class ForecasterError(Exception):
    """A user-facing error: its message is complete and printed as is."""


def run_guarded(prog: str, body: Callable[[], int]) -> int:
    """Run a subcommand body; turn user errors into one stderr line and exit code 1.

    Args:
        prog: the command's name as the user typed it, e.g. ``"forecaster evaluate"``.
        body: the work; returns the exit code.
    """
    try:
        return body()
    except ForecasterError as error:
        print(f"{prog}: error: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
