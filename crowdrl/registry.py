"""The mechanics shared by crowdrl's registries: reward terms (`crowdrl.rewards.registry`),
human models (`crowdrl.sim.humans`), predictors (`crowdrl.predict.base`), policies
(`crowdrl.policies.common`) and methods (`crowdrl.methods`). Each is a plain dict from name to
entry; `add` puts an entry in, `lookup` takes one out with an error that names the others."""

from __future__ import annotations

from typing import Any, TypeVar

T = TypeVar("T")


def same_definition(a: Any, b: Any) -> bool:
    """Whether two entries are the same definition: equal, or functions (an entry's ``fn``)
    from the same source lines. A script that is also imported as a plugin module registers
    its entries twice; that is not a clash."""
    if a is b or a == b:
        return True
    ca = getattr(getattr(a, "fn", a), "__code__", None)
    cb = getattr(getattr(b, "fn", b), "__code__", None)
    return (ca is not None and cb is not None and ca.co_filename == cb.co_filename
            and ca.co_firstlineno == cb.co_firstlineno)


def add(table: dict[str, T], name: str, entry: T, *, kind: str, replace: bool = False) -> T:
    """``table[name] = entry``; ValueError if another definition holds the name (unless
    ``replace``)."""
    if name in table and not replace and not same_definition(table[name], entry):
        raise ValueError(f"{kind} {name!r} is already registered (pass replace=True)")
    table[name] = entry
    return entry


def lookup(table: dict[str, T], name: str, *, kind: str, adder: str) -> T:
    """``table[name]``, or ValueError naming the registered names and how to add one."""
    if name not in table:
        raise ValueError(f"unknown {kind} {name!r}; registered: {sorted(table)} ({adder} adds "
                         "one; a plugin module registering it must be imported first)")
    return table[name]
