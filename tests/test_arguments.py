"""Every subcommand's ``--help``: plain text (no reStructuredText) and help on every option."""

import argparse
import importlib

import pytest

from forecaster.arguments import command_parser, plain_text
from forecaster.cli import SUBCOMMANDS


def _gaps(parser: argparse.ArgumentParser, names: tuple[str, ...] = ()) -> list[str]:
    """Options and positionals (of the parser and its subcommands) without help text."""
    gaps: list[str] = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                gaps += _gaps(sub, (*names, name))
        elif action.help is not argparse.SUPPRESS and not (action.help or "").strip():
            label = action.option_strings[0] if action.option_strings else action.dest
            gaps.append(" ".join((*names, label)))
    return gaps


@pytest.mark.parametrize("name", list(SUBCOMMANDS))
def test_help_is_plain_text_and_every_option_is_described(name, monkeypatch, capsys):
    shown: list[argparse.ArgumentParser] = []
    print_help = argparse.ArgumentParser.print_help

    def record(self, file=None):
        shown.append(self)
        print_help(self, file)

    monkeypatch.setattr(argparse.ArgumentParser, "print_help", record)
    module = importlib.import_module(SUBCOMMANDS[name][0])
    with pytest.raises(SystemExit) as exit_info:
        module.main(["--help"])
    assert exit_info.value.code == 0
    text = capsys.readouterr().out
    assert text.startswith(f"usage: forecaster {name}")
    assert "``" not in text and ":class:" not in text and ":func:" not in text
    assert len(shown) == 1
    assert _gaps(shown[0]) == []


def test_plain_text_strips_roles_literals_and_links():
    rst = "``forecaster train``: fit :class:`~forecaster.model.network.AMGAN` (:mod:`a.b`), `x`_::"
    assert plain_text(rst) == "forecaster train: fit AMGAN (a.b), x:"


def test_defaults_are_shown_unless_the_help_names_them(capsys):
    parser = command_parser("forecaster x", "Do ``x``.")
    parser.add_argument("--steps", type=int, default=5000, help="generator steps")
    parser.add_argument("--rate", type=float, default=25.0, help="Hz (default 25: the camera)")
    parser.add_argument("--quiet", action="store_true", help="no progress")
    parser.add_argument("--names", nargs="+", default=["a", "b"], help="which")
    parser.print_help()
    text = " ".join(capsys.readouterr().out.split())
    assert "Do x." in text
    assert "generator steps (default: 5000)" in text
    assert "(default 25: the camera)" in text and "(default: 25.0)" not in text
    assert "no progress (default" not in text
    assert "which (default: a b)" in text
