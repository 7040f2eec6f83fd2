"""A cheaper ``__init__`` for the frozen dataclasses built every control period (docs/flight-cost.md).

A frozen dataclass's generated ``__init__`` stores each field through ``object.__setattr__`` (its own
``__setattr__`` refuses): about 1.5 k instructions a field, so a 16-field ``AllocationResult`` cost ~30 k a period,
more than the arithmetic it carries. :func:`fast_frozen_init` replaces it with one that writes the instance's
``__dict__`` directly: the same signature, defaults, default factories and ``__post_init__``, the same instance
afterwards (still frozen: assigning a field raises ``FrozenInstanceError``; tests/test_fast_dataclass.py).
"""

from __future__ import annotations

import dataclasses

_MISSING_MARK = "_FAST_INIT_FACTORY"  # the default of a field built by its factory when not given


def fast_frozen_init(cls):
    """Class decorator, applied on top of ``@dataclass(frozen=True)`` (plain classes with ``__dict__`` only)."""
    params = getattr(cls, "__dataclass_params__", None)
    if params is None or not params.frozen or not params.init:
        raise TypeError(f"{cls.__name__}: fast_frozen_init needs a frozen dataclass with a generated __init__")
    if "__slots__" in cls.__dict__:
        raise TypeError(f"{cls.__name__}: fast_frozen_init writes __dict__; slots classes have none")
    fields = dataclasses.fields(cls)
    namespace: dict = {_MISSING_MARK: object()}
    arguments, body = [], ["    _d = self.__dict__"]
    for field in fields:
        if not field.init or field.kw_only or field._field_type is not dataclasses._FIELD:  # noqa: SLF001
            raise TypeError(f"{cls.__name__}.{field.name}: fast_frozen_init supports positional init fields only (no InitVar, kw_only)")
        name = field.name
        if field.default is not dataclasses.MISSING:
            namespace[f"_default_{name}"] = field.default
            arguments.append(f"{name}=_default_{name}")
            body.append(f"    _d[{name!r}] = {name}")
        elif field.default_factory is not dataclasses.MISSING:
            namespace[f"_factory_{name}"] = field.default_factory
            arguments.append(f"{name}={_MISSING_MARK}")
            body.append(f"    _d[{name!r}] = _factory_{name}() if {name} is {_MISSING_MARK} else {name}")
        else:
            arguments.append(name)
            body.append(f"    _d[{name!r}] = {name}")
    if hasattr(cls, "__post_init__"):
        body.append("    self.__post_init__()")
    source = f"def __init__(self, {', '.join(arguments)}):\n" + "\n".join(body) + "\n"
    exec(source, namespace)  # noqa: S102 (generated from the class's own field names, as dataclasses does)
    init = namespace["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__doc__ = cls.__init__.__doc__
    cls.__init__ = init
    return cls
