"""Which per-frame kernels run: the compiled ones of ``_fastframe`` (a C extension built by
``pip install -e .`` / ``colcon build`` when a C compiler is there) or the pure-Python code
they were written from (the reference, and the fallback when the extension is not built).

``HANDTRACK_PURE_PYTHON=1`` (any value but empty or ``0``) forces pure Python. ``ACTIVE``
says which one runs (``handtrack-bench-core`` prints it, the nodes log it at start-up).
"""
from __future__ import annotations

import os
from types import ModuleType

__all__ = ['PURE_ENV', 'ACTIVE', 'kernels', 'load']

PURE_ENV = 'HANDTRACK_PURE_PYTHON'


def load(environ=os.environ) -> tuple[ModuleType | None, str]:
    """(the extension module or None, a one-line description of what runs)."""
    if environ.get(PURE_ENV, '') not in ('', '0'):
        return None, f'pure Python ({PURE_ENV} is set)'
    try:
        from . import _fastframe
    except ImportError as exc:
        return None, f'pure Python (compiled kernels not built: {exc})'
    return _fastframe, 'compiled (handtrack_ros.core._fastframe)'


kernels, ACTIVE = load()
