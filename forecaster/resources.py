"""Where the package's own files are: bundled assets, shipped models, the source root.

One home for these paths, so a module's place in the package never decides where it looks.
"""

from __future__ import annotations

from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
ASSETS_DIR = PACKAGE_DIR / "assets"
MODELS_DIR = ASSETS_DIR / "models"
SKELETON_FILE = ASSETS_DIR / "h36m_skeleton.json"
DEMO_CLIP = ASSETS_DIR / "demo_clip.npz"
# holds forecaster/ and pipelines/: child processes run ``python -m`` from here
SOURCE_ROOT = PACKAGE_DIR.parent
