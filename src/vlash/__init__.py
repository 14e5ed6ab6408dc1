"""vlash: asynchronous inference for Vision-Language-Action policies with future-state awareness.

The core (``vlash.core``) and the runtime (``vlash.runtime``) import neither LeRobot nor any
model; integrations live in adapters at the edge.
"""

__version__ = "0.1.0"
