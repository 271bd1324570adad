"""``forecaster export-onnx``: the generator and aggregation as one self-contained ONNX graph.

Graph (opset :data:`OPSET`, dynamic batch axis B; C chains, L latent, n_used modelled
features, T_obs observed and T_fut predicted frames):

    observed        (B, T_obs, n_used) float32  normalised (Normalizer.normalize)
    actions         (B, C) int64                observed action per chain, -1 = no label
    noise           (B, C, L) float32           reparameterisation draws (zeros: z = mu)
    target_actions  (B, C) int64                target action per chain
    blend           (B, C, T_fut) float32       weight of the target per chain and step
    ->  future      (B, T_fut, n_used) float32  normalised

The latent bank (action-transfer targets) is baked in as a constant. Everything needed to
serve from the file alone sits in its ``metadata_props`` under the key :data:`META_KEY`,
as JSON: format, name, step, model config, chain names, normaliser (mean/std/used),
representation, layout, horizon, the torso template where the model has one, and
whether the checkpoint held a latent bank (a training run's does not: its bank is zeros).

The chain encoders are written as one ONNX ``GRU`` node each (onnxruntime runs a whole
sequence in one kernel; ``Generator._encode_gru_nodes``); the decoders feed their output
back, so they stay matrix products per step. :func:`check_gru_nodes` rejects any GRU
node whose ``linear_before_reset`` is not 1: PyTorch's GRU applies the reset gate after the hidden
linear layer, ``n = tanh(W_in x + b_in + r * (W_hn h + b_hn))``, which is ONNX's
``linear_before_reset=1``; with the ONNX default 0 the graph computes something else
without any error.
"""

from __future__ import annotations

import argparse
import io
import json
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any

from forecaster.arguments import command_parser
from forecaster.errors import ForecasterError, run_guarded

if TYPE_CHECKING:
    import onnx
    import torch

    from forecaster.model.network import AMGAN

PROG = "forecaster export-onnx"
OPSET = 17
META_KEY = "forecaster"
FORMAT = "forecaster-onnx/1"
INPUTS: tuple[str, ...] = ("observed", "actions", "noise", "target_actions", "blend")  # forward()
EXAMPLE_BATCH = 2  # traced with 2 rows; the batch axis is dynamic


def example_inputs(model: AMGAN, batch: int = EXAMPLE_BATCH) -> tuple[torch.Tensor, ...]:
    """Inputs of the graph's shapes and dtypes, in :data:`INPUTS` order (a blend is
    given, so the trace takes the control path)."""
    import torch

    g, config = model.generator, model.config
    chains = len(g.chain_names)
    return (
        torch.zeros(batch, config.observed, model.n_features),
        torch.full((batch, chains), -1, dtype=torch.long),
        torch.zeros(batch, chains, config.latent),
        torch.full((batch, chains), -1, dtype=torch.long),
        torch.zeros(batch, chains, config.predicted),
    )


def model_metadata(model: AMGAN, meta: dict[str, Any], name: str) -> dict[str, Any]:
    """The JSON stored beside the graph (see the module docstring).

    Args:
        model: the network.
        meta: the checkpoint's other entries (``load_checkpoint``'s second result).
        name: the model's name.
    """
    config = meta["config"].model
    return {
        "format": FORMAT,
        "name": name,
        "step": int(meta["step"]),
        "config": {key: getattr(config, key) for key in config.__dataclass_fields__},
        "chain_names": list(model.chain_names),
        "normalizer": meta["normalizer"],
        "representation": config.representation,
        "layout": config.layout,
        "horizon": config.predicted,
        "inputs": list(INPUTS),
        "torso_template": meta.get("torso_template"),
        "latent_bank": "latent_bank" in meta,
    }


def check_gru_nodes(graph: onnx.ModelProto) -> None:
    """Reject GRU nodes that do not compute PyTorch's GRU (see the module docstring).

    Raises:
        ForecasterError: naming each GRU node whose ``linear_before_reset`` is not 1.
    """
    bad = []
    for node in _all_nodes(graph.graph):
        if node.op_type != "GRU":
            continue
        value = next((a.i for a in node.attribute if a.name == "linear_before_reset"), 0)
        if value != 1:
            bad.append(f"{node.name or '<unnamed>'} (linear_before_reset={value})")
    if bad:
        raise ForecasterError(
            "ONNX GRU node(s) with linear_before_reset != 1 compute a different GRU than "
            f"PyTorch's: {', '.join(bad)}"
        )


def _all_nodes(graph: onnx.GraphProto) -> list[onnx.NodeProto]:
    """Every node of a graph and of its subgraphs (If/Loop/Scan bodies)."""
    nodes = []
    for node in graph.node:
        nodes.append(node)
        for attribute in node.attribute:
            if attribute.g is not None and attribute.g.node:
                nodes += _all_nodes(attribute.g)
            for sub in attribute.graphs:
                nodes += _all_nodes(sub)
    return nodes


def export_model(model: AMGAN, meta: dict[str, Any], name: str) -> bytes:
    """Export a model to ONNX bytes (graph + metadata), checked.

    Raises:
        ForecasterError: the exported graph fails the ONNX checker or :func:`check_gru_nodes`.
    """
    import onnx
    import torch

    buffer = io.BytesIO()
    with torch.no_grad(), warnings.catch_warnings():
        # the TorchScript exporter is deprecated (not removed) in torch 2.9+; its
        # constant-folding notes about strided slices are harmless here
        warnings.filterwarnings("ignore", category=DeprecationWarning)
        warnings.filterwarnings("ignore", message="Constant folding")
        # the encoders' initial GRU states are zeros of the input's (dynamic) batch size,
        # not a traced constant, so the fixed-batch warning does not apply (the parity
        # tests run batches of 1 and 8)
        warnings.filterwarnings("ignore", message="Exporting a model to ONNX with a batch_size")
        torch.onnx.export(
            model.generator,
            example_inputs(model),
            buffer,
            input_names=list(INPUTS),
            output_names=["future"],
            dynamic_axes={key: {0: "batch"} for key in (*INPUTS, "future")},
            opset_version=OPSET,
            dynamo=False,  # the TorchScript exporter: no onnxscript dependency
        )
    graph = onnx.load_from_string(buffer.getvalue())
    check_gru_nodes(graph)
    entry = graph.metadata_props.add()
    entry.key, entry.value = META_KEY, json.dumps(model_metadata(model, meta, name))
    graph.producer_name = "forecaster"
    try:
        onnx.checker.check_model(graph)
    except onnx.checker.ValidationError as error:
        raise ForecasterError(f"exported graph is not valid ONNX: {error}") from None
    return graph.SerializeToString()


def export_checkpoint(checkpoint: str | Path, name: str | None = None) -> bytes:
    """ONNX bytes of a checkpoint file (see :func:`export_model`)."""
    from forecaster.model.checkpoint import load_checkpoint

    model, meta = load_checkpoint(checkpoint)
    return export_model(model, meta, name or Path(checkpoint).stem)


def read_metadata(model: str | Path | bytes) -> dict[str, Any]:
    """The :data:`META_KEY` metadata of an ONNX file or its bytes.

    Raises:
        ForecasterError: the file is unreadable or carries no forecaster metadata.
    """
    import onnx

    label = "ONNX bytes" if isinstance(model, bytes) else str(model)
    try:
        if isinstance(model, bytes):
            graph = onnx.load_from_string(model)
        else:
            graph = onnx.load(str(model), load_external_data=False)
    except Exception as error:  # protobuf's DecodeError, OSError
        raise ForecasterError(f"{label}: not a readable ONNX model: {error}") from None
    entries = {prop.key: prop.value for prop in graph.metadata_props}
    if META_KEY not in entries:
        raise ForecasterError(f"{label}: no {META_KEY!r} metadata (not written by {PROG})")
    try:
        meta = json.loads(entries[META_KEY])
    except ValueError as error:
        raise ForecasterError(f"{label}: bad {META_KEY!r} metadata: {error}") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ForecasterError(f"{label}: metadata format is not {FORMAT}")
    return meta


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface of ``forecaster export-onnx``."""
    parser = command_parser(PROG, __doc__.split("\n")[0])
    parser.add_argument(
        "--checkpoint",
        required=True,
        metavar="NAME_OR_PATH",
        help="a shipped model ('default', 'benchmark') or a checkpoint file (RUN/best.pt)",
    )
    parser.add_argument("--out", required=True, metavar="MODEL.onnx", help="file to write")
    return parser


def _export(args: argparse.Namespace) -> int:
    from forecaster.model.shipped import resolve

    checkpoint = resolve(args.checkpoint, ".pt")
    out = Path(args.out)
    data = export_checkpoint(checkpoint, out.stem)
    try:
        out.write_bytes(data)
    except OSError as error:
        raise ForecasterError(f"cannot write {out}: {error}") from None
    print(f"{PROG}: wrote {out} ({len(data)} bytes, opset {OPSET}) from {checkpoint}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run ``forecaster export-onnx``; returns the exit code."""
    args = build_parser().parse_args(argv)
    return run_guarded(PROG, lambda: _export(args))


if __name__ == "__main__":
    raise SystemExit(main())
