"""Task adapters: features, frames and action units between an environment and the core."""
