"""The pinned protocols of the literature, and scoring any predictor with them.

The protocols (``protocols``: window draws, metrics, citations), scoring a predictor
over them (``scoring``), the baselines every model is measured against (``baselines``:
zero- and constant-velocity), the seeded input perturbation (``perturbation``) and the
control metrics that need no classifier (``control_metrics``).

May import: ``forecaster.data`` only, so training validates with the same code that
``forecaster evaluate`` runs. The commands that load models and report on them live in
``forecaster.reports``.
"""
