"""The commands (`gt-tracking-*`, `python scripts/<name>.py`), one module each. Importing any
of them runs this first: headless defaults for pygame and matplotlib (a command never opens a
window unless asked; a variable already set wins)."""

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("MPLBACKEND", "Agg")
