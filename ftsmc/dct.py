"""The DCT-II of a record (the chattering share's spectrum), without importing ``scipy.fft``.

A run's summary takes one DCT-II of its command at the end (:mod:`ftsmc.running_metrics`).
``import scipy.fft`` costs about 0.25 s here: its array-API layer walks numpy's namespace,
which imports ``numpy.ma``, ``numpy.f2py`` and ``scipy.special`` on the way. That was a quarter
of a 0.1 s run's wall time. The transform itself is scipy's compiled pocketfft module
(``scipy/fft/_pocketfft/pypocketfft``), which loads on its own in about 1 ms, because it
imports nothing of scipy.

:func:`dct_ii` calls that module with exactly the arguments ``scipy.fft.dct(x, type=2,
overwrite_x=True)`` passes it: norm "backward" (0), one worker, no orthogonalisation.
So it gives the same bytes (``tests/test_dct.py`` compares it with ``scipy.fft.dct``). Where
scipy keeps no such file (another scipy layout), it calls ``scipy.fft.dct`` itself. A
``scipy.fft`` imported before or after gets the same module: CPython keeps an extension
module by name and file, and this one is loaded under scipy's own name.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
from pathlib import Path

import numpy as np

__all__ = ["dct_ii"]

#: The name scipy imports its pocketfft module under. The module is loaded under this name, so
#: CPython's cache of extension modules hands scipy the same one when it imports it later.
_POCKETFFT_NAME = "scipy.fft._pocketfft.pypocketfft"

_kernel = None


def _scipy_dct(values: np.ndarray) -> np.ndarray:
    import scipy.fft

    return scipy.fft.dct(values, type=2, overwrite_x=True)


def _pocketfft_file() -> str | None:
    """Where the installed scipy keeps its compiled pocketfft module, or None."""
    spec = importlib.util.find_spec("scipy")
    if spec is None or spec.origin is None:
        return None
    folder = Path(spec.origin).parent / "fft" / "_pocketfft"
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        path = folder / ("pypocketfft" + suffix)
        if path.is_file():
            return str(path)
    return None


def _load_kernel():
    """scipy's pocketfft module, loaded alone; None where it cannot be found or loaded."""
    path = _pocketfft_file()
    if path is None:
        return None
    loader = importlib.machinery.ExtensionFileLoader(_POCKETFFT_NAME, path)
    module = importlib.util.module_from_spec(importlib.util.spec_from_loader(_POCKETFFT_NAME,
                                                                             loader))
    loader.exec_module(module)
    return module if callable(getattr(module, "dct", None)) else None


def _pocketfft():
    global _kernel
    if _kernel is None:
        try:
            _kernel = _load_kernel() or False
        except ImportError:
            _kernel = False
    return _kernel


def dct_ii(values: np.ndarray) -> np.ndarray:
    """The unnormalised DCT-II of a 1-D array, as ``scipy.fft.dct(values, type=2,
    overwrite_x=True)``: a float64 ``values`` may be overwritten by the result."""
    if values.ndim != 1:
        raise ValueError(f"values must be a 1-D array, got shape {values.shape}")
    if values.dtype != np.float64 or not values.flags.c_contiguous:
        values = np.ascontiguousarray(values, dtype=np.float64)
    kernel = _pocketfft()
    if not kernel:
        return _scipy_dct(values)
    # scipy.fft.dct's call, argument for argument: (x, type, axes, norm, out, workers,
    # orthogonalize) with norm 0 ("backward"), out=x (overwrite_x) and 1 worker.
    return kernel.dct(values, 2, (-1,), 0, values, 1, None)
