"""Symbolic layer: everything here depends on casadi and numpy only."""
