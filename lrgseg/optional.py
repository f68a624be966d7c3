"""Optional dependencies: imported where a feature needs them, with one clear line naming the extra to install."""

from __future__ import annotations

import importlib
from types import ModuleType

from lrgseg.errors import LrgsegError


def optional_import(module: str, extra: str, feature: str) -> ModuleType:
    """``import module``, or an error saying that ``feature`` needs ``pip install 'lrgseg[extra]'``."""
    try:
        return importlib.import_module(module)
    except ImportError:
        package = module.split(".")[0]
        raise LrgsegError(f"{feature} needs {package}, which is not installed: pip install 'lrgseg[{extra}]'") from None
