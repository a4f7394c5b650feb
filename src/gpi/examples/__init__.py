"""Worked examples that need no environment (the paper's 2D example)."""
