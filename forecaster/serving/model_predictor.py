"""The trained AM-GAN behind the service's stream predictor (``StreamPredictor``).

Per tick the service hands over every due stream's window and controls; this makes ONE
batched model call for all of them:

* each row's :class:`~forecaster.control.stream_controls.Controls` becomes the generator's control
  inputs (``forecaster.model.control_inputs``): ``action`` ramps every chain to the target over
  ``transition_frames`` predicted frames, each ``overrides`` chain follows its own action
  from the first frame (blend 1), no action leaves the observed motion alone;
* each window moves into the model's canonical body frame and the prediction back out
  (``forecaster.data.canonical_frame``), so streams may come in any global position and orientation.

The frames are the service's layout in mm; the model must be an xyz model of that layout.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from forecaster.control.stream_controls import Controls
from forecaster.data.canonical_frame import CanonicalFrame, Template, hip_position
from forecaster.errors import ForecasterError
from forecaster.model.control_inputs import row_control_inputs


class ModelStreamPredictor:
    """A ``TorchPredictor`` or ``OnnxPredictor`` serving live streams. Not thread-safe.

    Args:
        predictor: the loaded model (``forecaster.model.runtime.load_predictor``).
        layout: the service's layout.
        canonical: move windows into the model's body frame (off: the frames must already
            be root-relative with the global rotation removed, as the training data).

    Raises:
        ForecasterError: the model is not an xyz model of ``layout``, or the layout has no
            hip joint for the canonical frame.
    """

    def __init__(self, predictor: Any, layout: str, canonical: bool = True) -> None:
        if predictor.representation != "xyz" or predictor.layout != layout:
            raise ForecasterError(
                f"the service streams {layout} joint positions; model {predictor.name!r} "
                f"predicts {predictor.representation} {predictor.layout} features"
            )
        self.predictor = predictor
        self.layout = layout
        self.name = predictor.name
        self.runtime = predictor.runtime
        self.template: Template | None = None
        if canonical:
            hip_position(layout)  # fails early for layouts without a hip
            stored = predictor.torso_template
            self.template = Template.for_model(stored, predictor.normalizer, layout)

    @property
    def mirror_average(self) -> bool:
        """Whether each forecast is mirror-averaged (the model's setting; serve's banner)."""
        return bool(self.predictor.config.mirror_average)

    @property
    def normalize_proportions(self) -> str:
        """The model's own proportions stage (``model.normalize_proportions``: ``off``,
        ``model`` or ``stream``), applied inside the model call, after the service's."""
        return str(self.predictor.config.normalize_proportions)

    def predict(
        self, observed: np.ndarray, horizon: int, controls: Sequence[Controls]
    ) -> np.ndarray:
        """Forecast every row in one model call (see ``StreamPredictor.predict``).

        Args:
            observed: (B, T_obs, J * 3) frames in mm, any global position/orientation.
            horizon: frames to predict.
            controls: B control states.

        Returns:
            (B, horizon, J * 3) float32 in the stream's frame.
        """
        batch, frames, size = observed.shape
        if len(controls) != batch:
            raise ForecasterError(f"{len(controls)} control states for {batch} rows")
        inputs = row_control_inputs(controls, self.predictor.chain_names, horizon)
        window = np.asarray(observed, np.float64)
        frame = None
        if self.template is not None:
            joints = window.reshape(batch, frames, -1, 3)
            frame = CanonicalFrame.fit(joints, self.template, self.layout)
            window = frame.to_model(joints).reshape(batch, frames, size)
        future = self.predictor.predict(
            window, horizon, inputs.actions, None, inputs.target_actions, inputs.blend
        )
        if frame is not None:
            future = frame.to_stream(future.reshape(batch, horizon, -1, 3))
        return future.reshape(batch, horizon, size).astype(np.float32)
