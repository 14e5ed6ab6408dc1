"""Deployment runtime: one engine for every inference mode and every clock."""
