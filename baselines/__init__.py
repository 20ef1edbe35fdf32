"""Baseline controllers: the paper's game-theoretic decisions and simple references."""
