"""Benchmarks: CLI commands that print a table and write JSON (`--json FILE`)."""
