"""The commands that measure trained models, and what they write.

``forecaster evaluate`` (``evaluate``: a baseline or a model on a pinned protocol, with
optional perturbed input replayed through the service's stream buffer),
``forecaster evaluate-control`` (``control_eval``: action transfer and chain control,
judged by classifier families) and ``forecaster ablation`` (``ablation``: the paper's
Table 3).

May import anything below it: data, evaluation (the pure protocols and scoring), model,
control and serving. Only the release tools (model cards) import it.
"""
