"""Evaluation: protocols, the episode harness, statistics, videos."""
