"""Guarded imports for optional parts: the error names the extra that installs them."""
from __future__ import annotations

import importlib


class MissingExtraError(ImportError):
    pass


def require(module: str, extra: str, purpose: str):
    """Import `module` or raise an error that says `pip install -e ".[extra]"`."""
    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise MissingExtraError(
            f"{purpose} needs the optional package {module!r}, which is not installed "
            f"({e}). Install it with: pip install -e \".[{extra}]\"") from None
