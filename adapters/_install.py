"""Run-time wrapping of host functions and methods, restored exactly by ``uninstall()``.

A :class:`Patch` replaces one attribute of a module or a class by a wrapper and remembers what was there: the raw
class-dict entry (so ``staticmethod``/``classmethod`` descriptors come back as they were) or the fact that the attribute
was inherited (then the wrapper is deleted again, leaving the class dict as it was). :func:`loss_scope` is the loss hook
for monolithic loops: while the host's training function runs, ``torch.Tensor.backward`` adds the V2G term to the
scalar loss the host back-propagates (its single ``backward()`` per step), and is restored when the function returns.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable, Iterator
from typing import Any

import torch

from v2g.errors import ConfigError

__all__ = ["Installation", "Patch", "loss_scope"]

_MARK = "__v2g_adapter_patch__"


def _inherited(owner: Any, name: str) -> Any:
    """The raw class-dict entry ``name`` resolves to (keeps staticmethod/classmethod descriptors), else getattr."""
    for klass in getattr(owner, "__mro__", ())[1:]:
        if name in vars(klass):
            return vars(klass)[name]
    return getattr(owner, name)


class Patch:
    """Replaces ``owner.name`` by ``make_wrapper(original)`` until :meth:`undo`.

    Args:
        owner: a module or a class.
        name: the attribute (a function or a method).
        make_wrapper: ``fn(original) -> wrapper``; ``original`` is the plain function (unwrapped from a
            staticmethod/classmethod descriptor, unbound for methods).

    Raises:
        ConfigError: the attribute is missing, is not callable, or is already wrapped by a v2g adapter.
    """

    def __init__(
        self, owner: Any, name: str, make_wrapper: Callable[[Callable[..., Any]], Callable[..., Any]]
    ) -> None:
        if not hasattr(owner, name):
            raise ConfigError(
                f"install: {getattr(owner, '__name__', owner)!r} has no attribute {name!r}; check "
                "that the host version matches docs/integration (or patch manually).",
                actual=name,
            )
        own = vars(owner)
        self.owner, self.name = owner, name
        self._had_own = name in own
        raw = own[name] if self._had_own else _inherited(owner, name)
        if getattr(raw, _MARK, False) or getattr(getattr(raw, "__func__", None), _MARK, False):
            raise ConfigError(
                f"install: {getattr(owner, '__name__', owner)}.{name} is already wrapped by a v2g "
                "adapter; uninstall() the first adapter before installing another."
            )
        self._raw = raw
        descriptor = type(raw) if isinstance(raw, (staticmethod, classmethod)) else None
        func = raw.__func__ if descriptor is not None else raw
        if not callable(func):
            raise ConfigError(f"install: {getattr(owner, '__name__', owner)}.{name} is not callable.")
        wrapper = functools.wraps(func)(make_wrapper(func))
        setattr(wrapper, _MARK, True)
        self._installed = descriptor(wrapper) if descriptor is not None else wrapper
        setattr(owner, name, self._installed)
        self.active = True

    def undo(self) -> None:
        """Puts back exactly what was there; raises if something else re-wrapped the attribute meanwhile."""
        if not self.active:
            return
        current = vars(self.owner).get(self.name)
        if current is not self._installed:
            raise ConfigError(
                f"uninstall: {getattr(self.owner, '__name__', self.owner)}.{self.name} was replaced "
                "after the v2g adapter wrapped it; undo the later patch first."
            )
        if self._had_own:
            setattr(self.owner, self.name, self._raw)
        else:
            delattr(self.owner, self.name)
        self.active = False


class Installation:
    """The patches of one ``install()``; :meth:`uninstall` undoes them in reverse order (idempotent)."""

    def __init__(self) -> None:
        self.patches: list[Patch] = []

    def wrap(
        self, owner: Any, name: str, make_wrapper: Callable[[Callable[..., Any]], Callable[..., Any]]
    ) -> None:
        """Adds one :class:`Patch`; on failure every patch made so far is undone before the error propagates."""
        try:
            self.patches.append(Patch(owner, name, make_wrapper))
        except Exception:
            self.uninstall()
            raise

    @property
    def active(self) -> bool:
        return any(p.active for p in self.patches)

    def uninstall(self) -> None:
        for patch in reversed(self.patches):
            patch.undo()
        self.patches = []


class _ScopeState:
    busy = False


@contextlib.contextmanager
def loss_scope(extra_term: Callable[[torch.Tensor], torch.Tensor | None]) -> Iterator[None]:
    """While active, ``loss.backward()`` on a scalar loss that requires grad back-propagates ``loss + extra``.

    ``extra_term(loss)`` gets the host's loss (for the cap) and returns the term to add, or None. Non-scalar
    backward calls, calls with an explicit ``gradient`` and calls made while the term itself is being computed pass
    through untouched. ``torch.Tensor.backward`` is restored on exit, also after an exception.
    """
    original = vars(torch.Tensor)["backward"]
    if getattr(
        original, _MARK, False
    ):  # re-entered (a host training function calling itself): one term per step
        yield
        return
    state = _ScopeState()

    def backward(
        self: torch.Tensor,
        gradient: Any = None,
        retain_graph: Any = None,
        create_graph: bool = False,
        inputs: Any = None,
    ) -> Any:
        target = self
        if gradient is None and not state.busy and self.requires_grad and self.ndim == 0:
            state.busy = True
            try:
                extra = extra_term(self)
            finally:
                state.busy = False
            if extra is not None:
                target = self + extra
        return original(target, gradient, retain_graph, create_graph, inputs)

    wrapped = functools.wraps(original)(backward)
    setattr(wrapped, _MARK, True)
    torch.Tensor.backward = wrapped  # type: ignore[method-assign]
    try:
        yield
    finally:
        torch.Tensor.backward = original  # type: ignore[method-assign]
