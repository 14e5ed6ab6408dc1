"""Moved to `vlash.runtime.interfaces` (kept until every import is switched)."""

from vlash.runtime.interfaces import ChunkPolicy, Observation, RTCGuidance

__all__ = ["ChunkPolicy", "Observation", "RTCGuidance"]
