"""The subcommands' command-line parsers: plain help text, defaults shown, numbers checked.

Command descriptions come from module docstrings written in reStructuredText;
:func:`plain_text` strips the markup so ``--help`` reads as prose. Every subcommand builds
its parser with :func:`command_parser`, whose :class:`DefaultsFormatter` appends
``(default: X)`` to an option whose help does not already name its default. Numeric
options take :func:`at_least` as their type, so a bad value is refused while parsing,
before any work starts.
"""

from __future__ import annotations

import argparse
import re
from collections.abc import Callable

from forecaster.errors import ForecasterError

_ROLE = re.compile(r":[a-z]+(?::[a-z]+)?:`(~?)([^`]+)`")  # :class:`~a.B` -> B, :mod:`a.b` -> a.b
_LITERAL = re.compile(r"``(.+?)``")
_INTERPRETED = re.compile(r"`([^`]+)`_{0,2}")


def plain_text(text: str) -> str:
    """Strip reStructuredText markup: roles, ``literals``, `links`_ and ``::`` blocks."""
    text = _ROLE.sub(lambda m: m.group(2).rsplit(".", 1)[-1] if m.group(1) else m.group(2), text)
    text = _LITERAL.sub(r"\1", text)
    text = _INTERPRETED.sub(r"\1", text)
    return re.sub(r"(\S)::$", r"\1:", text, flags=re.MULTILINE)


def _number(kind: type, ok: Callable[[float], bool], rule: str) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {kind.__name__}, got {text!r}") from None
        if not ok(value):
            raise argparse.ArgumentTypeError(f"must be {rule}, got {text}")
        return value

    parse.__name__ = kind.__name__  # argparse names the type in its own messages
    return parse


def at_least(minimum: float, kind: type = int) -> Callable[[str], float]:
    """An argparse ``type``: a number (``int`` or ``float``) ``>= minimum``."""
    return _number(kind, lambda value: value >= minimum, f">= {minimum:g}")


def more_than(minimum: float) -> Callable[[str], float]:
    """An argparse ``type``: a float ``> minimum``."""
    return _number(float, lambda value: value > minimum, f"> {minimum:g}")


def _shown(value: object) -> str:
    if isinstance(value, list | tuple):
        return " ".join(str(v) for v in value)
    return str(value)


class DefaultsFormatter(argparse.HelpFormatter):
    """Appends ``(default: X)`` to option help that does not mention its default."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        help_text = action.help or ""
        default = action.default
        if (
            action.option_strings
            and default not in (None, False, argparse.SUPPRESS)
            and default != []
            and "default" not in help_text.lower()
        ):
            shown = _shown(default).replace("%", "%%")
            help_text = f"{help_text} (default: {shown})" if help_text else f"(default: {shown})"
        return help_text


class RawEpilogFormatter(DefaultsFormatter, argparse.RawDescriptionHelpFormatter):
    """As :class:`DefaultsFormatter`, keeping the description's and epilog's line breaks."""


def command_parser(
    prog: str, description: str, epilog: str | None = None, **kwargs: object
) -> argparse.ArgumentParser:
    """The parser of one subcommand, its texts stripped of markup.

    Args:
        prog: e.g. ``"forecaster evaluate"``.
        description: one line or paragraph (reStructuredText allowed).
        epilog: optional text after the options, printed with its line breaks kept.
        kwargs: further :class:`argparse.ArgumentParser` arguments.
    """
    return argparse.ArgumentParser(
        prog=prog,
        description=plain_text(description.strip()),
        epilog=plain_text(epilog) if epilog else None,
        formatter_class=RawEpilogFormatter if epilog else DefaultsFormatter,
        **kwargs,
    )


MIRROR_AVERAGE_CHOICES = ("model", "on", "off")


def add_mirror_average_argument(parser: argparse.ArgumentParser, scope: str = "") -> None:
    """``--mirror-average {model,on,off}``: override a model's ``mirror_average``
    (applied with :func:`forecaster.model.runtime.set_mirror_average`)."""
    parser.add_argument(
        "--mirror-average",
        choices=MIRROR_AVERAGE_CHOICES,
        default="model",
        help=f"{scope}average the forecast with the mirrored forecast of the mirrored window "
        "(model.mirror_average; default: as the model was shipped or trained)",
    )


def check_mirror_average(choice: str, where: str) -> None:
    """Refuse a mirror-average choice outside :data:`MIRROR_AVERAGE_CHOICES` (a config built
    in code; the command lines check theirs while parsing).

    Raises:
        ForecasterError: naming ``where`` and the choices.
    """
    if choice not in MIRROR_AVERAGE_CHOICES:
        raise ForecasterError(
            f"{where}: mirror averaging is {', '.join(MIRROR_AVERAGE_CHOICES)}, got {choice!r}"
        )
