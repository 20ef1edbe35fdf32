import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("MPLBACKEND", "Agg")
# the suite compiles on first use, as numba does (tests/test_first_use.py runs the interpreted start)
os.environ.setdefault("GT_TRACKING_ENV_FIRST_USE", "compile")
