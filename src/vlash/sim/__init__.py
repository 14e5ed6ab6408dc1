"""Simulated robots for tests, demos and the dynamic-task benchmark (pure numpy, batched)."""
