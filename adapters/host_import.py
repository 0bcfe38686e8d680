"""Importing a host's training module on a machine without its compiled extensions or heavy dependencies.

:func:`host_modules` puts a host checkout first on ``sys.path`` and installs two import finders for the duration of a
``with`` block:

- in front: the names in ``stub`` (the host's CUDA extensions, e.g. ``diff_surfel_rasterization``), and compiled
  extension modules (``.so``/``.pyd``) inside the checkout, become stub modules;
- at the end (consulted only when no other finder knows a module): a module that is missing from this environment
  becomes a stub module when the import statement is in the host's own code. Imports made by installed libraries are
  left alone, so a library's optional dependency still raises as usual.

A dependency that is installed but cannot be imported as the host expects (``from pycolmap import SceneManager`` in
another version, a library whose import fails here) is stubbed too by :func:`import_host_module`, which then imports
again (a bounded number of times).
Stub modules hand out stub classes for any attribute: they can be called, subclassed, used as decorators and
iterated (empty), so module-level host code runs; nothing they return is meaningful. On exit every module imported
inside the block is removed from ``sys.modules``, modules of the same names imported before are put back, and
``sys.path`` and the working directory are restored.
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.abc
import importlib.machinery
import linecache
import os
import re
import sys
import types
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

__all__ = ["HostImport", "host_modules", "import_host_module", "is_stub"]

_IMPORT_LINE = re.compile(r"^(?:from\s+([A-Za-z_][\w.]*)\s+import\b|import\s+([A-Za-z_][\w.]*))")
_IMPORTLIB_FILES = ("<frozen importlib", os.path.dirname(importlib.__file__))


def _dunder(name: str) -> bool:
    return name.startswith("__") and name.endswith("__")


class _StubMeta(type):
    def __getattr__(cls, name: str) -> Any:
        if _dunder(name):
            raise AttributeError(name)
        return _stub_class(f"{cls.__qualname__}.{name}")


class _Stub(metaclass=_StubMeta):
    """Any attribute, call or iteration of a stub gives another stub (or nothing)."""

    __v2g_stub__ = True

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        pass

    def __getattr__(self, name: str) -> Any:
        if _dunder(name):
            raise AttributeError(name)
        return _stub_class(f"{type(self).__qualname__}.{name}")()

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return _Stub()

    def __iter__(self) -> Iterator[Any]:
        return iter(())

    def __bool__(self) -> bool:
        return False


def _stub_class(qualname: str) -> type:
    return _StubMeta(qualname.rsplit(".", 1)[-1], (_Stub,), {"__qualname__": qualname, "__v2g_stub__": True})


class _StubModule(types.ModuleType):
    __v2g_stub__ = True

    def __getattr__(self, name: str) -> Any:
        if _dunder(name):
            raise AttributeError(name)
        value = _stub_class(f"{self.__name__}.{name}")
        setattr(self, name, value)
        return value


def is_stub(obj: Any) -> bool:
    """Whether ``obj`` is a stub module, a stub class or a stub's instance (a host class deriving from a stub is not)."""
    if isinstance(obj, types.ModuleType):
        return isinstance(obj, _StubModule)
    return "__v2g_stub__" in vars(obj if isinstance(obj, type) else type(obj))


class _StubLoader(importlib.abc.Loader):
    def create_module(self, spec: importlib.machinery.ModuleSpec) -> types.ModuleType:
        module = _StubModule(spec.name)
        module.__path__ = []  # a package: its submodules are stubs too
        return module

    def exec_module(self, module: types.ModuleType) -> None:
        pass


class HostImport:
    """State of one :func:`host_modules` block: the checkout, the stubbed names, the finders.

    Attributes:
        root: the checkout folder put first on ``sys.path``.
        stubbed: names of the modules that became stubs, in the order they were imported.
    """

    def __init__(self, root: Path, stub: Sequence[str], code_root: Path | None = None) -> None:
        self.root = root.resolve()
        self.code_root = (code_root or root).resolve()
        self.always = set(stub)
        self.stubbed: list[str] = []
        self.shadowed: dict[str, types.ModuleType] = {}  # modules of this environment hidden during the block
        self._loader = _StubLoader()

    def hide(self, top: str) -> None:
        """Takes ``top`` and its submodules out of ``sys.modules`` until the block ends."""
        for key in [k for k in sys.modules if k == top or k.startswith(top + ".")]:
            module = sys.modules.pop(key)
            if not self._in_root(getattr(module, "__file__", None)):
                self.shadowed.setdefault(key, module)

    def _spec(self, fullname: str) -> importlib.machinery.ModuleSpec:
        if fullname not in self.stubbed:
            self.stubbed.append(fullname)
        return importlib.machinery.ModuleSpec(fullname, self._loader, is_package=True)

    def _parent_is_stub(self, fullname: str) -> bool:
        parent = fullname.rpartition(".")[0]
        return bool(parent) and is_stub(sys.modules.get(parent))

    def _in_root(self, filename: str | None, root: Path | None = None) -> bool:
        if not filename or not os.path.isabs(filename):  # "<frozen importlib._bootstrap>", "<string>"
            return False
        try:
            return Path(filename).resolve().is_relative_to(root or self.root)
        except (OSError, ValueError):
            return False

    def _from_host(self) -> bool:
        """Whether the import statement being executed is in the host's code (the first non-importlib frame)."""
        frame: types.FrameType | None = sys._getframe(2)
        while frame is not None:
            name = frame.f_code.co_filename
            if (
                not name.startswith(_IMPORTLIB_FILES[0])
                and not name.startswith(_IMPORTLIB_FILES[1])
                and name != __file__
            ):
                return self._in_root(name, self.code_root)
            frame = frame.f_back
        return False

    class Front(importlib.abc.MetaPathFinder):
        def __init__(self, owner: HostImport) -> None:
            self.owner = owner

        def find_spec(self, fullname: str, path: Any, target: Any = None) -> Any:
            owner = self.owner
            if fullname.split(".")[0] in owner.always or self.owner._parent_is_stub(fullname):
                return owner._spec(fullname)
            spec = importlib.machinery.PathFinder.find_spec(fullname, path)
            if (
                spec is not None
                and isinstance(spec.loader, importlib.machinery.ExtensionFileLoader)
                and owner._in_root(spec.origin)
            ):
                return owner._spec(fullname)  # a compiled extension shipped in (or built into) the checkout
            return None

    class Back(importlib.abc.MetaPathFinder):
        def __init__(self, owner: HostImport) -> None:
            self.owner = owner

        def find_spec(self, fullname: str, path: Any, target: Any = None) -> Any:
            if self.owner._from_host() or self.owner._parent_is_stub(fullname):
                return self.owner._spec(fullname)
            return None


def _top_level_names(root: Path) -> set[str]:
    names = set()
    for entry in root.iterdir():
        if entry.is_dir() and (entry / "__init__.py").exists():
            names.add(entry.name)
        elif entry.suffix == ".py":
            names.add(entry.stem)
    return names


@contextlib.contextmanager
def host_modules(
    root: str | os.PathLike[str],
    *,
    stub: Sequence[str] = (),
    chdir: bool = True,
    code_root: str | os.PathLike[str] | None = None,
) -> Iterator[HostImport]:
    """A block inside which the host checkout at ``root`` imports with its extensions and missing deps stubbed.

    Args:
        root: the folder holding the host's training module (e.g. GenFusion's ``Reconstruction/``).
        stub: top-level module names always stubbed (the host's compiled CUDA extensions).
        chdir: run the block in ``root`` (hosts read paths relative to their folder).
        code_root: the folder of the host's own code whose missing imports become stubs (default ``root``).

    Yields:
        The :class:`HostImport` state (``stubbed`` lists the modules that became stubs).
    """
    state = HostImport(Path(root), stub, Path(code_root) if code_root is not None else None)
    before = dict(sys.modules)
    for name in _top_level_names(state.root) | set(stub):  # e.g. a `datasets` already imported from elsewhere
        if any(
            not state._in_root(getattr(m, "__file__", None))
            for k, m in sys.modules.items()
            if k == name or k.startswith(name + ".")
        ):
            state.hide(name)
    front, back = HostImport.Front(state), HostImport.Back(state)
    path_before, cwd = list(sys.path), os.getcwd()
    sys.path.insert(0, str(state.root))
    sys.meta_path.insert(0, front)
    sys.meta_path.append(back)
    importlib.invalidate_caches()
    try:
        if chdir:
            os.chdir(state.root)
        yield state
    finally:
        os.chdir(cwd)
        for finder in (front, back):
            if finder in sys.meta_path:
                sys.meta_path.remove(finder)
        sys.path[:] = path_before
        for key in [k for k in sys.modules if k not in before or k in state.shadowed]:
            del sys.modules[key]
        sys.modules.update(state.shadowed)
        importlib.invalidate_caches()


def _failing_import(state: HostImport, error: BaseException) -> str | None:
    """The top-level module of the host's import statement that raised ``error`` (the innermost host frame of the
    traceback, if its line is an import of a module outside the checkout), else None."""
    tb, line = error.__traceback__, None
    while tb is not None:
        if state._in_root(tb.tb_frame.f_code.co_filename, state.code_root):
            line = linecache.getline(tb.tb_frame.f_code.co_filename, tb.tb_lineno).strip()
        tb = tb.tb_next
    match = _IMPORT_LINE.match(line or "")  # the first line of a (possibly parenthesised) import statement
    if match is None:
        return None
    return (match.group(1) or match.group(2)).split(".")[0]


def import_host_module(state: HostImport, name: str, *, retries: int = 20) -> types.ModuleType:
    """Imports ``name`` inside a :func:`host_modules` block.

    A dependency that cannot be imported here although it is installed (an ``ImportError`` naming a module whose
    names differ in this environment's version, or any error raised while the host imports it) is stubbed and the
    import retried, up to ``retries`` times. Errors in the host's own modules propagate.
    """
    host_names = _top_level_names(state.root)
    for _ in range(retries + 1):
        loaded = set(sys.modules)
        try:
            return importlib.import_module(name)
        except Exception as e:  # classified below, re-raised unless a dependency is to blame
            culprit = _failing_import(state, e)
            if culprit is None and isinstance(e, ImportError) and e.name:
                culprit = e.name.split(".")[0]
            if not culprit or culprit in state.always or culprit in host_names:
                raise
            state.always.add(culprit)
            state.hide(culprit)
            for key in [k for k in sys.modules if k not in loaded]:
                del sys.modules[key]  # drop the half-imported host modules, then try again
            importlib.invalidate_caches()
    raise ImportError(f"import_host_module: {name} still fails after stubbing {retries} modules.", name=name)
