"""The perception tests sit in one folder per stage (tests mirror pipeline/perception); the synthetic
scenes they share (perception_scenes.py) live here, so this folder goes on sys.path for all of them
(pytest's rootdir-relative imports put only each test file's own folder there)."""

import sys
from pathlib import Path

_HERE = str(Path(__file__).resolve().parent)
if _HERE not in sys.path:
    sys.path.insert(0, _HERE)
