"""Moved to `vlash.policies.loading` (below both `vlash run` and `vlash serve`, which share
it); re-exported here for `vlash run` and its callers."""

from __future__ import annotations

from vlash.policies.loading import PolicyFactory, PolicySource, resolve_source

__all__ = ["PolicyFactory", "PolicySource", "resolve_source"]
