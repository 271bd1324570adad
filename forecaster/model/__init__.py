"""The AM-GAN network and everything that makes, stores and runs it.

The network (``network``, one readable module), its losses and configs, training and
steering, validation during training, checkpoints, the shipped models and their manifest
(``shipped``), ONNX export, the runtimes that serve it (``runtime``), the baseline
predictors and the action classifiers used to steer and judge control.

May import: ``forecaster.data`` and ``forecaster.evaluation`` (the pinned protocols and
scoring, which import nothing above data).
Never a renderer (no OpenCV) and nothing of control, serving, net or above.
"""
