"""The package's one lazy-loading mechanism: a module bound at import time, loaded on first use.

``pd = lazy_module("pandas")`` at the top of a module names the dependency where a reader
looks for it, and costs nothing until an attribute is read (``pd.DataFrame``); then the module
is imported once (through ``importlib``, under the import lock, so threads are safe) and every
later read is a lookup in ``sys.modules``. A command therefore imports only what it runs:
``gnss-outliers ingest`` never loads pandas' plotting, MLflow, onnxruntime or torch.

Use it for a heavy third-party module or a sibling of this package that a light module needs
on one path only. ``isinstance(x, pd.DataFrame)`` and calls work as usual; ``from M import N``
of a lazy module's name is not lazy (it loads at once), so call sites read ``m.N``.
"""

from __future__ import annotations

import importlib
import sys
import types


class LazyModule(types.ModuleType):
    """A stand-in for module ``name`` that imports it on the first attribute read."""

    def __init__(self, name: str):
        super().__init__(name, f"lazily loaded module {name}")
        self.__dict__["_lazy_target"] = name

    def __getattr__(self, attr: str):
        # only called for names not in the stand-in's own __dict__ (i.e. every real name)
        module = sys.modules.get(self.__dict__["_lazy_target"])
        if module is None:
            module = importlib.import_module(self.__dict__["_lazy_target"])
        return getattr(module, attr)

    def __dir__(self):
        return dir(importlib.import_module(self.__dict__["_lazy_target"]))

    def __repr__(self) -> str:
        loaded = self.__dict__["_lazy_target"] in sys.modules
        return f"<lazy module {self.__dict__['_lazy_target']!r} ({'loaded' if loaded else 'not loaded'})>"


def lazy_module(name: str) -> types.ModuleType:
    """Module ``name`` itself when it is already imported, else a :class:`LazyModule`."""
    return sys.modules.get(name) or LazyModule(name)


def is_loaded(name: str) -> bool:
    """Whether module ``name`` has really been imported (not only bound lazily)."""
    return name in sys.modules
