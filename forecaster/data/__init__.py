"""Human3.6M and everything about poses before any network touches them.

Reading the dataset (``h36m``), the skeleton and its kinematic chains (``skeleton``),
rotations, model features and their normalisation (``features``), the canonical body
frame of live streams (``canonical_frame``), training windows (``training_windows``),
pose augmentations (``augmentation``) and motion recordings on disk (``recordings``).

May import: ``forecaster.errors``, ``forecaster.resources`` and numpy/torch. Nothing else
of the project: every other subpackage builds on this one.
"""
