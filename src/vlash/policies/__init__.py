"""Chunk policies: the protocol the engine calls, and the policies vlash ships."""
