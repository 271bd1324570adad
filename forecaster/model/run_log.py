"""The record a training run keeps in its directory: config.json, metrics.csv, curves.png.

``metrics.csv`` has one row per logging interval (training losses averaged over the
interval, the step rate and learning rate) and one row per validation (validation
metrics), one row for both when they fall on the same step; columns a row does not have
are empty. On resume, rows past the checkpoint's
step are dropped, so the file matches the run as if it had never been interrupted
(exactly so when ``checkpoint_every`` is a multiple of ``log_every``: the losses of an
interval cut by a kill are otherwise averaged over its resumed part only).
Only the process given ``enabled=True`` (rank 0) writes.
"""

from __future__ import annotations

import csv
import json
import math
from collections import defaultdict
from pathlib import Path
from typing import TYPE_CHECKING

from tqdm import tqdm

from forecaster.model.config import RunConfig

if TYPE_CHECKING:  # matplotlib is imported only when a figure is drawn
    from matplotlib.figure import Figure

BASE_COLUMNS = ("step", "wall_s", "steps_per_s", "lr")
FEW_POINTS = 20  # curves with this many points or fewer get markers (one point is no line)


def format_validation(step: int, metrics: dict[str, float], unit: str) -> str:
    """One line per validation: errors by horizon with their units, then the protocol's.

    Args:
        step: the generator step.
        metrics: as :func:`forecaster.model.validation.validation_error`.
        unit: of the model-space errors: ``mm`` (xyz) or ``rad`` (expmap).
    """

    def horizons(prefix: str) -> str:
        return " ".join(
            f"{name[len(prefix) :]}ms {value:.4g}"
            for name, value in metrics.items()
            if name.startswith(prefix) and name[len(prefix) :].isdigit()
        )

    parts = [f"step {step} val S11 ({unit}, model space): {horizons('val_err_')}"]
    if "val_err_mean" in metrics:
        mean = f"mean {metrics['val_err_mean']:.4g}"
        if "val_err_mean_nolabel" in metrics:
            mean += f" (no action label {metrics['val_err_mean_nolabel']:.4g})"
        parts[0] += f", {mean}"
    for protocol, protocol_unit in (("dense256", "mm"), ("srnn8", "rad")):
        if any(name.startswith(f"{protocol}_") for name in metrics):
            parts.append(f"{protocol} ({protocol_unit}): {horizons(f'{protocol}_')}")
    if "val_gt" in metrics:
        parts.append(f"gt loss {metrics['val_gt']:.4g}")
    return " | ".join(parts)


class RunLog:
    """Writes a run directory's record.

    Args:
        out_dir: the run directory (created if needed).
        config: the run configuration, written as ``config.json``.
        train_names: names of the training losses, in column order.
        enabled: False for processes that must not write (ranks other than 0).
        resume_step: when resuming, the checkpoint's step (later rows are dropped).
    """

    def __init__(
        self,
        out_dir: Path,
        config: RunConfig,
        train_names: list[str],
        enabled: bool = True,
        resume_step: int | None = None,
    ) -> None:
        self.out_dir, self.enabled = Path(out_dir), enabled
        self.metrics_path = self.out_dir / "metrics.csv"
        self.columns: list[str] | None = None
        self.train_names = list(train_names)
        self._sums: dict[str, float] = defaultdict(float)
        self._count = 0
        self._last: tuple[int, float] | None = None
        self._held: dict | None = None  # a training row waiting for its step's validation
        self.unit = "mm" if config.model.representation == "xyz" else "rad"
        if not enabled:
            return
        self.out_dir.mkdir(parents=True, exist_ok=True)
        (self.out_dir / "config.json").write_text(json.dumps(config.to_dict(), indent=2) + "\n")
        if resume_step is not None and self.metrics_path.is_file():
            with open(self.metrics_path, newline="") as handle:
                reader = csv.DictReader(handle)
                self.columns = list(reader.fieldnames or [])
                rows = [row for row in reader if int(row["step"]) <= resume_step]
            self._write_rows(rows, mode="w")
        elif resume_step is None and self.metrics_path.exists():
            self.metrics_path.unlink()

    def start(self, step: int, wall_s: float) -> None:
        """Mark where training (re)starts, for the first interval's step rate."""
        self._last = (step, wall_s)

    def add(self, logs: dict[str, float]) -> None:
        """Accumulate one step's losses."""
        for name, value in logs.items():
            self._sums[name] += value
        self._count += 1

    def flush_train(
        self, step: int, wall_s: float, lr: float, hold: bool = False
    ) -> dict[str, str]:
        """Write the interval's averaged losses; returns them formatted for the progress bar.

        Args:
            hold: a validation of this step follows: its row takes these losses too.
        """
        means = {name: total / max(self._count, 1) for name, total in self._sums.items()}
        self._sums.clear()
        self._count = 0
        rate = math.nan
        if self._last is not None and wall_s > self._last[1]:
            rate = (step - self._last[0]) / (wall_s - self._last[1])
        self._last = (step, wall_s)
        row = {"step": step, "wall_s": round(wall_s, 2), "steps_per_s": round(rate, 3), "lr": lr}
        row |= {name: f"{value:.6g}" for name, value in means.items()}
        if hold:
            self._held = row
        else:
            self._write(row)
        shown = ("loss", "gt_pose", "critic_w_pose", "critic_w_chain")
        return {name: f"{means[name]:.4g}" for name in shown if name in means}

    def validation(self, step: int, wall_s: float, metrics: dict[str, float], bar: tqdm) -> None:
        """Write a validation row, print it, and redraw ``curves.png``."""
        if not self.enabled:
            return
        if self.columns is None:
            self.columns = [*BASE_COLUMNS, *self.train_names, *metrics]
        row = {"step": step, "wall_s": round(wall_s, 2)}
        if self._held is not None:
            if self._held["step"] == step:
                row = self._held
            else:
                self._write(self._held)
            self._held = None
        self._write(row | {name: f"{value:.6g}" for name, value in metrics.items()})
        bar.write(format_validation(step, metrics, self.unit))
        self.plot()

    def plot(self) -> None:
        """Draw ``curves.png`` from ``metrics.csv`` (:func:`curves_figure`)."""
        if not self.enabled or not self.metrics_path.is_file():
            return
        with open(self.metrics_path, newline="") as handle:
            rows = list(csv.DictReader(handle))
        curves_figure(rows, self.columns or []).savefig(self.out_dir / "curves.png", dpi=80)

    def _write(self, row: dict) -> None:
        if self.enabled and self.columns is not None:
            self._write_rows([row], mode="a")

    def _write_rows(self, rows: list[dict], mode: str) -> None:
        new = mode == "w" or not self.metrics_path.is_file()
        with open(self.metrics_path, mode, newline="") as handle:
            writer = csv.DictWriter(handle, self.columns, restval="", extrasaction="ignore")
            if new:
                writer.writeheader()
            writer.writerows(rows)


def curves_figure(rows: list[dict[str, str]], columns: list[str]) -> Figure:
    """Losses, critics, validation and benchmark panels of ``metrics.csv`` rows."""
    from matplotlib.figure import Figure  # the Agg canvas; no pyplot, no display

    figure = Figure(figsize=(16, 4), layout="constrained")
    losses, critics, validation, protocol = figure.subplots(1, 4)
    for axis, names, title in (
        (losses, ("loss", "gt_pose", "gt_chain"), "training losses"),
        (critics, ("critic_w_chain", "critic_w_pose"), "critics' Wasserstein estimates"),
        (validation, [c for c in columns if c.startswith("val_err_")], "validation"),
        (
            protocol,
            [c for c in columns if c.split("_")[0] in ("srnn8", "dense256")],
            "benchmark protocol (S11)",
        ),
    ):
        for name in names:
            points = [(int(r["step"]), float(r[name])) for r in rows if r.get(name)]
            if points:
                marker = "o" if len(points) <= FEW_POINTS else None
                axis.plot(*zip(*points, strict=True), label=name, marker=marker)
        axis.set_title(title)
        axis.set_xlabel("step")
        if axis.lines:
            axis.legend(fontsize="small")
    losses.set_yscale("log")
    return figure
