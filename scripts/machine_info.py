"""What the results scripts say about the machine they ran on."""

from __future__ import annotations

from pathlib import Path


def cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo; "unknown CPU" elsewhere). Step times differ 2-3x
    between the machines these tables come from, and the closed loops that amplify rounding can
    end differently on another CPU (docs/notebook/2026-12-supervisor.md)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown CPU"


def blas_core() -> str:
    """The kernels numpy's bundled OpenBLAS picked for this CPU (``Haswell``, ``SkylakeX``, ...;
    "unknown BLAS core" where that cannot be asked). OpenBLAS chooses them at run time, and
    kernels for another instruction set sum in another order, so the same code and inputs can
    round differently on another CPU."""
    import ctypes
    import glob

    import numpy as np

    for lib in sorted(glob.glob(str(Path(np.__file__).parent.parent / "numpy.libs" / "lib*openblas*.so*"))):
        try:
            handle = ctypes.CDLL(lib)
        except OSError:
            continue
        for name in ("scipy_openblas_get_corename64_", "scipy_openblas_get_corename", "openblas_get_corename"):
            fn = getattr(handle, name, None)
            if fn is not None:
                fn.restype = ctypes.c_char_p
                return f"OpenBLAS {fn().decode()}"
    return "unknown BLAS core"


def cpu_text() -> str:
    """``AMD EPYC, OpenBLAS Haswell kernels, torch AVX2``: what the machine lines say about the CPU."""
    import torch

    return f"{cpu_model()}, {blas_core()} kernels, torch {torch.backends.cpu.get_cpu_capability()}"
