"""Errors the runtime raises instead of executing something unsafe or hanging."""


class RuntimeFault(RuntimeError):
    """Base class: the engine stopped because continuing could execute a wrong action."""


class ObservationError(RuntimeFault):
    """The robot returned an observation the policy cannot be conditioned on."""


class ChunkError(RuntimeFault):
    """A policy returned a chunk of the wrong shape or with non-finite values."""


class InferenceError(RuntimeFault):
    """The policy raised while computing a chunk (the worker's traceback is in the message)."""


class InferenceTimeoutError(RuntimeFault):
    """An inference did not return within the configured timeout."""


class WorkerDiedError(RuntimeFault):
    """The inference worker process exited while the engine still needed it."""


class CorrectorError(RuntimeFault):
    """A per-tick corrector returned an action of the wrong shape, or raised."""
