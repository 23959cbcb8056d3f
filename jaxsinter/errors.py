"""Exceptions raised on bad input. Every message names the field and the offending value; every
command line parses its arguments with :class:`ArgumentParser`, so a bad argument is one line too."""
import argparse


class InputError(ValueError):
    """Invalid user input (packing, schedule, configuration, measured data)."""

    def __init__(self, field: str, value, reason: str):
        self.field = field
        self.value = value
        self.reason = reason
        super().__init__(f"{field} = {value!r}: {reason}")

    def __reduce__(self):  # picklable (raised in a worker process, re-raised by its parent)
        return type(self), (self.field, self.value, self.reason)


def check_keys(table, allowed, where: str, what: str = "key") -> None:
    """InputError ``{where}.{key}`` for the first key of ``table`` not in ``allowed`` (a misspelt key
    must never fall back silently to a default); ``what`` says what a key is in the message (e.g.
    "key for kind 'lognormal'"). The one strict-key rule of every configuration and description."""
    allowed = set(allowed)
    for k in table:
        if k not in allowed:
            raise InputError(f"{where}.{k}" if where else str(k), table[k], f"unknown {what}; allowed: {sorted(allowed)}")


class ArgumentParser(argparse.ArgumentParser):
    """argparse's parser whose bad-argument error is one line on stderr (``error: PROG: message``)
    and exit status 2, instead of the usage dump (argparse makes subcommand parsers of the same class)."""

    def error(self, message):
        self.exit(2, f"error: {self.prog}: {message}\n")


class NeighborListError(RuntimeError):
    """The neighbour list could not hold every contact even after reallocation."""


class SolverError(RuntimeError):
    """A step's rate solve did not converge (CG reached ``cg_maxiter``) or the state is not finite."""


class StallError(RuntimeError):
    """The step collapsed for many steps; the message names the particles and contacts holding it."""
