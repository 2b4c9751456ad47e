"""PEP 562 lazy exports for a package's curated API: names import their module on first access, so importing the
package loads nothing heavy (torch, Open3D)."""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterable
from typing import Any


def lazy_exports(
    package: str, namespace: dict[str, Any], exports: dict[str, str], public: Iterable[str]
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """`__getattr__` and `__dir__` for `package`: `exports` maps each public name to its module (relative to the
    package); `public` is the package's `__all__`, which must name exactly the exported names."""
    public = list(public)
    if set(public) != set(exports):  # one list for the checkers, one map for the loader
        raise RuntimeError(f"{package}: __all__ and the lazy exports differ: {sorted(set(public) ^ set(exports))}")

    def __getattr__(name: str) -> Any:
        module = exports.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f"{package}.{module}"), name)
        namespace[name] = value  # later lookups skip this function
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(public))

    return __getattr__, __dir__
