"""forecaster: streaming, real-time 3D human-motion forecasting with AM-GAN.

AM-GAN: "Aggregated Multi-GANs for Controlled 3D Human Motion Prediction", AAAI 2021.
Nothing runs at import; see ``forecaster.cli`` for the entry points.
"""

__version__ = "0.1.0"
