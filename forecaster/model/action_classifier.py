"""Action-recognition classifiers that measure controlled predictions.

There is no ground truth for action transfer or chain control, so (as action-conditioned
motion generation is measured, e.g. Guo et al. 2020 "Action2Motion") a classifier trained
on real motion of the training subjects judges what action generated motion shows.

One classifier per *view*: ``body`` sees every joint; one per chain (``torso``,
``left_arm``, ...) sees only that chain's joints, so chain-control success is judged on
the controlled chain alone and cannot be earned by the other chains. Input: root-relative
xyz windows (T, J, 3) in mm of the ``h36m17`` layout; positions and velocities go through
a small temporal network with mean and max pooling over time, so any length >= 8 frames
works. Three families (``arch``): a temporal CNN (``cnn``), a GRU (``gru``) and an MLP on
per-window statistics that ignores frame order (``mlp``: mean, std, min and max over time
of every feature), so a success judged by one family can be re-judged by models that
share none of its architecture (``evaluate-control --cross-check``).

``forecaster train-classifier --out checkpoints/classifier.pt`` trains and
saves all views and prints their per-action accuracy on S11.
"""

from __future__ import annotations

import json
import pickle
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from forecaster.arguments import at_least, command_parser
from forecaster.data.features import WindowDataset, to_features
from forecaster.data.h36m import ACTIONS, TRAIN_SUBJECTS, VALIDATION_SUBJECTS, load_subjects
from forecaster.data.skeleton import CHAIN_NAMES, chains
from forecaster.errors import ForecasterError, run_guarded

VIEWS: tuple[str, ...] = ("body", *CHAIN_NAMES)
ARCHS: tuple[str, ...] = ("cnn", "gru", "mlp")


@dataclass(frozen=True)
class ClassifierConfig:
    """Classifier architecture and training schedule."""

    layout: str = "h36m17"
    arch: str = "cnn"
    window: int = 20
    hidden: int = 96
    kernel: int = 5
    layers: int = 3
    dropout: float = 0.2
    steps: int = 1500
    batch: int = 128
    lr: float = 2e-3
    weight_decay: float = 1e-4
    seed: int = 0
    velocity_scale: float = 10.0


def view_joints(view: str, layout: str) -> list[int]:
    """Layout joint positions a view sees."""
    if view == "body":
        return sorted(j for js in chains(layout).values() for j in js)
    if view not in CHAIN_NAMES:
        raise ForecasterError(f"unknown view {view!r}; choose one of: {', '.join(VIEWS)}")
    return list(chains(layout)[view])


class ActionClassifier(nn.Module):
    """One view's joints (B, T, J_view, 3) mm -> (B, 15) logits.

    Per frame, normalised positions and scaled velocities; then ``layers`` temporal
    convolutions (``cnn``) or a ``layers``-deep GRU (``gru``), mean and max over time; or
    (``mlp``) mean, std, min and max over time, then ``layers`` fully connected layers.
    """

    def __init__(self, cfg: ClassifierConfig, n_joints: int) -> None:
        super().__init__()
        if cfg.arch not in ARCHS:
            raise ForecasterError(f"unknown classifier arch {cfg.arch!r}; choose one of: "
                                  f"{', '.join(ARCHS)}")  # fmt: skip
        self.arch = cfg.arch
        self.velocity_scale = cfg.velocity_scale
        self.register_buffer("mean", torch.zeros(n_joints * 3))
        self.register_buffer("std", torch.ones(n_joints * 3))
        channels = n_joints * 6
        if cfg.arch == "gru":
            self.body = nn.GRU(channels, cfg.hidden, cfg.layers, batch_first=True,
                               dropout=cfg.dropout if cfg.layers > 1 else 0.0)  # fmt: skip
        elif cfg.arch == "mlp":
            blocks = []
            for i in range(cfg.layers):
                blocks += [nn.Linear(4 * channels if i == 0 else cfg.hidden, cfg.hidden),
                           nn.ReLU(), nn.Dropout(cfg.dropout)]  # fmt: skip
            blocks.append(nn.Linear(cfg.hidden, 2 * cfg.hidden))  # the head's input width
            self.body = nn.Sequential(*blocks)
        else:
            blocks: list[nn.Module] = []
            for i in range(cfg.layers):
                blocks += [
                    nn.Conv1d(channels if i == 0 else cfg.hidden, cfg.hidden, cfg.kernel,
                              padding=cfg.kernel // 2),
                    nn.ReLU(),
                    nn.Dropout(cfg.dropout),
                ]  # fmt: skip
            self.body = nn.Sequential(*blocks)
        self.head = nn.Linear(2 * cfg.hidden, len(ACTIONS))

    def forward(self, joints: torch.Tensor) -> torch.Tensor:
        x = joints.flatten(2)  # (B, T, J*3)
        pos = (x - self.mean) / self.std
        vel = torch.diff(x, dim=1, prepend=x[:, :1]) / self.std * self.velocity_scale
        feats = torch.cat([pos, vel], -1)  # (B, T, J*6)
        if self.arch == "mlp":
            stats = [feats.mean(1), feats.std(1, unbiased=False), feats.amin(1), feats.amax(1)]
            return self.head(torch.relu(self.body(torch.cat(stats, -1))))
        if self.arch == "gru":
            h = self.body(feats)[0].transpose(1, 2)  # (B, H, T)
        else:
            h = self.body(feats.transpose(1, 2))  # (B, H, T)
        return self.head(torch.cat([h.mean(-1), h.amax(-1)], -1))


@dataclass
class ClassifierBank:
    """The trained classifiers of every view, with their config."""

    cfg: ClassifierConfig
    models: dict[str, ActionClassifier]

    def predict(self, joints: np.ndarray, view: str = "body") -> np.ndarray:
        """Most likely action index per window.

        Args:
            joints: (B, T, J, 3) root-relative mm in the bank's layout (all J joints).
        """
        model = self.models[view]
        sel = view_joints(view, self.cfg.layout)
        with torch.no_grad():
            x = torch.as_tensor(joints[:, :, sel], dtype=torch.float32)
            return model(x).argmax(-1).numpy()

    def require_views(self, views: tuple[str, ...], what: str) -> None:
        """Refuse a bank that lacks some of ``views`` (``what`` names it in the message)."""
        missing = [v for v in views if v not in self.models]
        if missing:
            raise ForecasterError(f"{what} lacks the views {', '.join(missing)}")

    def save(self, path: str | Path) -> None:
        torch.save(
            {
                "config": asdict(self.cfg),
                "views": {v: m.state_dict() for v, m in self.models.items()},
            },
            path,
        )

    @classmethod
    def load(cls, path: str | Path) -> ClassifierBank:
        try:
            blob = torch.load(path, map_location="cpu", weights_only=True)
            cfg = ClassifierConfig(**blob["config"])
            models = {}
            for view, state in blob["views"].items():
                model = ActionClassifier(cfg, len(view_joints(view, cfg.layout)))
                model.load_state_dict(state)
                models[view] = model.eval()
        except (
            OSError,
            RuntimeError,
            KeyError,
            TypeError,
            ValueError,
            EOFError,
            pickle.UnpicklingError,
        ) as error:
            raise ForecasterError(f"cannot load classifier {path}: {error}") from None
        return cls(cfg, models)


def _windows(seqs: dict, layout: str) -> tuple[list[np.ndarray], list[int]]:
    feats = [to_features(s, "xyz", layout).astype(np.float32) for s in seqs.values()]
    labels = [ACTIONS.index(key[1]) for key in seqs]
    return feats, labels


def train_view(
    cfg: ClassifierConfig, view: str, train: WindowDataset, progress: bool = True
) -> ActionClassifier:
    """Train one view's classifier on random windows of the training subjects."""
    torch.manual_seed(cfg.seed)
    sel = view_joints(view, cfg.layout)
    model = ActionClassifier(cfg, len(sel))
    sample = np.stack([train[i][0].numpy() for i in range(min(len(train), 4000))])
    sample = sample.reshape(sample.shape[:2] + (-1, 3))[:, :, sel].reshape(-1, len(sel) * 3)
    model.mean.copy_(torch.from_numpy(sample.mean(0)))
    model.std.copy_(torch.from_numpy(sample.std(0) + 1.0))
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, cfg.lr, total_steps=cfg.steps)
    loader = torch.utils.data.DataLoader(train, batch_size=cfg.batch, shuffle=False)
    it, begin = iter(loader), time.perf_counter()
    model.train()
    for step in range(cfg.steps):
        try:
            obs, _, label = next(it)
        except StopIteration:
            it = iter(loader)
            obs, _, label = next(it)
        x = obs.reshape(obs.shape[:2] + (-1, 3))[:, :, sel]
        loss = nn.functional.cross_entropy(model(x), label, label_smoothing=0.1)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        if progress and (step + 1) % 250 == 0:
            rate = (step + 1) / (time.perf_counter() - begin)
            print(f"  {view}: step {step + 1}/{cfg.steps} loss {loss.item():.3f} "
                  f"({rate:.0f} steps/s)", file=sys.stderr, flush=True)  # fmt: skip
    return model.eval()


def accuracy_by_action(bank: ClassifierBank, seqs: dict, view: str) -> dict[str, float]:
    """Per-action accuracy on every non-overlapping window of real sequences."""
    w = bank.cfg.window
    hits: dict[str, list[bool]] = {}
    for (_, action, _), seq in seqs.items():
        xyz = to_features(seq, "xyz", bank.cfg.layout).reshape(len(seq), -1, 3)
        n = len(xyz) // w
        windows = xyz[: n * w].reshape(n, w, -1, 3)
        pred = bank.predict(windows, view)
        hits.setdefault(action, []).extend((pred == ACTIONS.index(action)).tolist())
    return {a: float(np.mean(v)) for a, v in hits.items()}


def main(argv: list[str] | None = None) -> int:
    parser = command_parser(
        "forecaster train-classifier",
        "Train the action classifiers (every view) on the training subjects "
        "and report per-action accuracy on S11.",
    )
    parser.add_argument("--data-dir", help="Human3.6M expmap release")
    parser.add_argument("--out", required=True, help="output .pt")
    parser.add_argument(
        "--steps", type=at_least(1), default=ClassifierConfig.steps, help="training steps"
    )
    parser.add_argument("--seed", type=int, default=ClassifierConfig.seed, help="random seed")
    parser.add_argument(
        "--hidden", type=at_least(1), default=ClassifierConfig.hidden, help="hidden units"
    )
    parser.add_argument(
        "--kernel", type=at_least(1), default=ClassifierConfig.kernel, help="cnn: kernel size"
    )
    parser.add_argument(
        "--arch", default=ClassifierConfig.arch, choices=ARCHS, help="classifier family"
    )
    parser.add_argument(
        "--layers", type=at_least(1), default=ClassifierConfig.layers, help="layers"
    )
    parser.add_argument(
        "--views",
        nargs="+",
        default=list(VIEWS),
        choices=VIEWS,
        help="one classifier per view: the whole body or one chain",
    )
    args = parser.parse_args(argv)

    def body() -> int:
        from forecaster.data.h36m import default_data_dir

        root = Path(args.data_dir) if args.data_dir else default_data_dir()
        cfg = ClassifierConfig(
            steps=args.steps,
            seed=args.seed,
            hidden=args.hidden,
            kernel=args.kernel,
            arch=args.arch,
            layers=args.layers,
        )
        feats, labels = _windows(load_subjects(root, TRAIN_SUBJECTS), cfg.layout)
        train = WindowDataset(feats, labels, observed=cfg.window, future=0,
                              length=cfg.steps * cfg.batch, seed=cfg.seed)  # fmt: skip
        models = {v: train_view(cfg, v, train) for v in args.views}
        bank = ClassifierBank(cfg, models)
        bank.save(args.out)
        val = load_subjects(root, VALIDATION_SUBJECTS)
        report = {}
        for view in args.views:
            acc = accuracy_by_action(bank, val, view)
            report[view] = {"mean": float(np.mean(list(acc.values()))), "per_action": acc}
            print(f"{view:<10} S11 accuracy {report[view]['mean']:.3f}")
        Path(args.out).with_suffix(".json").write_text(json.dumps(report, indent=1))
        return 0

    return run_guarded("forecaster classifier", body)


if __name__ == "__main__":
    raise SystemExit(main())
