"""Refusing shared use of objects that carry state from call to call (docs/reliability.md).

A method wrapped with :func:`exclusive` raises :class:`ConcurrentUseError` when a second thread enters
it (or another exclusive method of the same object) while a first thread is inside; re-entry from the
same thread is allowed, and handing an object over to another thread once the first has left is not
sharing. The object makes its guard with :func:`init_guard` before any exclusive call. Controllers
(control/base.py) and the :class:`~flexbee_opt.plant.Plant` use it.
"""

from __future__ import annotations

import functools
import threading


class ConcurrentUseError(RuntimeError):
    """A stateful object (a controller, a plant) entered by a second thread while another was inside it."""


def init_guard(obj, kind: str) -> None:
    """Give ``obj`` the lock :func:`exclusive` needs; ``kind`` names it in the error ("controller", "plant")."""
    obj._guard = threading.RLock()  # held by the thread inside (re-entrant: it may call its own methods)
    obj._guard_kind = kind


def exclusive(method):
    """Wrap a method so that a second thread entering while another is inside raises ConcurrentUseError.

    The guard is a re-entrant lock taken without waiting: the thread inside holds it (as often as it re-entered), so
    a second thread's attempt fails at once; one non-blocking acquire and a release per call (it runs every control
    period on the controller and the plant)."""
    @functools.wraps(method)
    def guarded(self, *args, **kwargs):
        guard = self._guard
        if not guard.acquire(False):
            kind = self._guard_kind
            raise ConcurrentUseError(
                f"{type(self).__name__}.{method.__name__} entered by a second thread while another is inside: "
                f"a {kind} carries state from step to step; use one {kind} per thread")
        try:
            return method(self, *args, **kwargs)
        finally:
            guard.release()
    guarded._exclusive = True
    return guarded
