"""Ctrl-C and SIGTERM are never a failed plan.

Python raises a signal's KeyboardInterrupt in whatever code runs when the signal arrives. Inside
a C extension's call (CasADi's SWIG wrappers, numpy converting a CasADi matrix) the extension may
turn it into an error of its own, e.g. ``SystemError: ... returned a result with an exception
set``, with the KeyboardInterrupt as its cause. The planning code catches errors to fall back
instead of breaking the simulation; it must let these through, or a Ctrl-C only makes one plan
fall back and the run goes on to its end.
"""

from __future__ import annotations

__all__ = ["interrupt_behind", "raise_if_interrupted"]


def interrupt_behind(exc: BaseException) -> KeyboardInterrupt | None:
    """The KeyboardInterrupt ``exc`` is or was raised from (its cause or context chain), if any."""
    seen: set[int] = set()
    cur: BaseException | None = exc
    while cur is not None and id(cur) not in seen:
        if isinstance(cur, KeyboardInterrupt):
            return cur
        seen.add(id(cur))
        cur = cur.__cause__ or cur.__context__
    return None


def raise_if_interrupted(exc: BaseException) -> None:
    """Raise the KeyboardInterrupt behind ``exc``, if there is one; else return."""
    stop = interrupt_behind(exc)
    if stop is not None:
        raise stop from None
