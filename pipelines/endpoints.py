"""The endpoint flags every pipeline takes, with the same defaults, so they find each other.

Who binds and who connects (documented once, here and in ``docs/protocol.md``):

- ``--frames``: ``forecaster serve`` binds a SUB socket; publishers (``replay``, pose
  estimators via ``FramePublisher``) connect PUB sockets.
- ``--predictions``: ``serve`` binds a PUB socket; ``listen``, ``record`` and
  ``PredictionSubscriber`` connect SUB sockets.
- ``--control``: ``serve`` binds a ROUTER socket; ``control`` and ``ControlClient``
  connect REQ sockets.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

from forecaster.streamconfig import StreamConfig


@dataclass(frozen=True)
class Endpoints:
    """The three service endpoints."""

    frames: str
    predictions: str
    control: str


def add_endpoint_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--frames``, ``--predictions`` and ``--control`` to a command's parser."""
    defaults = StreamConfig()
    group = parser.add_argument_group("endpoints (the same defaults for every command)")
    group.add_argument(
        "--frames",
        metavar="ENDPOINT",
        help=f"frame input, bound by serve (default {defaults.frames_endpoint})",
    )
    group.add_argument(
        "--predictions",
        metavar="ENDPOINT",
        help=f"prediction output, bound by serve (default {defaults.predictions_endpoint})",
    )
    group.add_argument(
        "--control",
        metavar="ENDPOINT",
        help=f"control requests, bound by serve (default {defaults.control_endpoint})",
    )


def endpoints_from(args: argparse.Namespace, config: StreamConfig | None = None) -> Endpoints:
    """The endpoints given on the command line, else those of ``config`` (or the defaults)."""
    config = StreamConfig() if config is None else config
    return Endpoints(
        frames=args.frames or config.frames_endpoint,
        predictions=args.predictions or config.predictions_endpoint,
        control=args.control or config.control_endpoint,
    )
