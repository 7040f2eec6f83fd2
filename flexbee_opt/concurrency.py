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
    obj._guard = threading.Lock()
    obj._inside = None  # (thread id, depth) of the thread inside, or None
    obj._guard_kind = kind


def exclusive(method):
    """Wrap a method so that a second thread entering while another is inside raises ConcurrentUseError."""
    @functools.wraps(method)
    def guarded(self, *args, **kwargs):
        me = threading.get_ident()
        with self._guard:
            owner = self._inside
            if owner is not None and owner[0] != me:
                kind = self._guard_kind
                raise ConcurrentUseError(
                    f"{type(self).__name__}.{method.__name__} entered by a second thread while another is inside: "
                    f"a {kind} carries state from step to step; use one {kind} per thread")
            self._inside = (me, 1 if owner is None else owner[1] + 1)
        try:
            return method(self, *args, **kwargs)
        finally:
            with self._guard:
                depth = self._inside[1] - 1
                self._inside = None if depth == 0 else (me, depth)
    guarded._exclusive = True
    return guarded
