"""One instruction set for numpy on every machine of this kind, so that a run does not depend
on which CPU runs it.

numpy picks some kernels (exp, log, reductions, ...) by the CPU at import: AVX-512 ones where
the CPU has it, AVX2 ones elsewhere, and the two differ in the last bit. A learning run
amplifies that bit: the same seed gave cartpole balance returns of 181.8 and 182.9 in its
third episode on two machines of this kind (2026-12-24), and equal runs once numpy was held
at AVX2 on both. `pin()` holds it there (NPY_DISABLE_CPU_FEATURES, and OpenBLAS's Haswell
kernels, AVX2 with FMA), which every x86-64 server since 2013 runs. It must run before numpy
is imported: `models/__init__.py` and the command line do it first; `pinned()` says whether
it took effect, and a program that imported numpy before worldplan is warned.
"""

from __future__ import annotations

import os
import sys
import warnings

DISABLED = "X86_V4 AVX512_ICL AVX512_SPR AVX512F AVX512CD AVX512_SKX AVX512_CLX AVX512_CNL"
"""numpy's AVX-512 dispatch targets, by the names of numpy 2.4 and of earlier releases."""
SETTINGS = {"NPY_DISABLE_CPU_FEATURES": DISABLED, "OPENBLAS_CORETYPE": "Haswell"}


def pin() -> None:
    """Hold numpy at AVX2 in this process and its children, unless numpy is already imported
    (then nothing changes here, and a RuntimeWarning says so where numpy runs its AVX-512
    kernels) or the environment says otherwise."""
    if "numpy" in sys.modules:
        if not pinned():
            warnings.warn(
                "numpy was imported before worldplan and runs its AVX-512 kernels, so this "
                "process's runs differ in the last bit from the same seeds run elsewhere: "
                "import worldplan first, or set NPY_DISABLE_CPU_FEATURES as models/cpu.py does",
                RuntimeWarning,
                stacklevel=2,
            )
        return
    for name, value in SETTINGS.items():
        os.environ.setdefault(name, value)


def pinned() -> bool:
    """Whether numpy runs none of its AVX-512 kernels in this process."""
    from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__

    wide = [name for name in __cpu_dispatch__ if "512" in name or name == "X86_V4"]
    return not any(__cpu_features__.get(name, False) for name in wide)


pin()  # on import: `models/__init__.py` imports this module before anything else
