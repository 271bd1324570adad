"""Live 3D pose from a camera, a video or an image folder: ``forecaster estimate``.

The estimator (MediaPipe Pose, ``docs/estimator.md``) runs in a worker process in its own
virtual environment (``.venv-estimator``, ``make estimator``): MediaPipe's pins (numpy<2,
protobuf<5, the non-headless OpenCV) must not touch the core environment. The worker
(``worker``) reads and paces the frames and sends MediaPipe's 33 landmarks over a pipe
(``channel``); everything after that runs in the core environment: the landmark ->
``h36m17`` map (``mapping``), retargeting to the model's skeleton (``retarget``), the rule
for joints the estimator cannot see (``visibility``) and the worker's launcher
(``session``).

May import: ``forecaster.data``, ``forecaster.errors`` and numpy. ``worker`` and
``channel`` import only the standard library, numpy and (``worker``) OpenCV and
MediaPipe, since they run in the estimator's environment without the project installed;
nothing in the core environment imports ``worker``.
"""
