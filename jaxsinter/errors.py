"""Exceptions raised on bad input. Every message names the field and the offending value."""


class InputError(ValueError):
    """Invalid user input (packing, schedule, configuration, measured data)."""

    def __init__(self, field: str, value, reason: str):
        self.field = field
        self.value = value
        self.reason = reason
        super().__init__(f"{field} = {value!r}: {reason}")


class NeighborListError(RuntimeError):
    """The neighbour list could not hold every contact even after reallocation."""


class SolverError(RuntimeError):
    """A step's rate solve did not converge (CG reached ``cg_maxiter``) or the state is not finite."""


class StallError(RuntimeError):
    """The step collapsed for many steps; the message names the particles and contacts holding it."""
