"""CasADi Functions called through preallocated buffers, and compiled to C in the background.

Calling a Function the ordinary way costs several microseconds of argument conversion; a
`Kernel` keeps Fortran-ordered numpy arrays bound to the Function's buffer, so a call is a
copy of the inputs that changed plus `trigger()`. With `jit=True` the Function is also
generated as C, compiled with gcc into a cache folder and swapped in when ready: planning
never waits for the compiler, and a second process finds the library already built.

Compiled and interpreted kernels agree bit for bit: the C is built without contracting
multiply-adds, and every function it calls is the one the interpreter calls (the C
library's exp, log, sqrt) or has its exact results (`C_PRELUDE`). So a run does not depend
on whether or when a compile lands. The cache is keyed by the generated source, the
prelude, the compiler flags and the CPU (the flags say `-march=native`, which changes the
instructions but not the results), so a folder shared by machines of different kinds never
hands one a library built for another. A build takes one of 16 locks by its key, so that
two processes never build the same library twice while different libraries build side by
side; loading and eviction take the folder's lock, and when the libraries pass
`cache_max_bytes` the least recently used go.
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import hashlib
import logging
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import threading
import weakref
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

log = logging.getLogger(__name__)

COMPILER_FLAGS = (
    "-O3",
    "-march=native",
    "-ffp-contract=off",
    "-fPIC",
    "-shared",
    "-Wno-int-conversion",
)
"""-ffp-contract=off: gcc would otherwise fuse `a*b + c` into FMA instructions, which round
once where CasADi's interpreter rounds twice; without fusion the compiled and interpreted
graphs compute the same operations and agree bit for bit (no -ffast-math: nothing is
reassociated, and -march=native changes the instructions, not the rounding).
-Wno-int-conversion: CasADi 3.8 emits `casadi_copy(0, 0, 0 + i*0)` for an empty context, an
error since gcc 14."""
C_PRELUDE = """\
#include <math.h>
/* worldplan: fmin and fmax inline, with the C library's results (for equal arguments the
   first; for one NaN the other; the sign of a NaN from two may differ). gcc keeps them
   calls into libm unless -ffinite-math-only, which would change other results. */
static inline double worldplan_fmin(double x, double y) { return x <= y ? x : (y != y ? x : y); }
static inline double worldplan_fmax(double x, double y) { return x >= y ? x : (y != y ? x : y); }
#define fmin worldplan_fmin
#define fmax worldplan_fmax
"""
"""Prepended to every generated source (CasADi's C calls fmin and fmax from math.h by name).
tanh is in the graph itself (`models.networks.tanh`), so nothing else needs replacing."""
_executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="worldplan-jit")
_compiled: dict[int, tuple[weakref.ref, Future[ca.Function | None]]] = {}
_compiled_lock = threading.Lock()


def cache_dir() -> Path:
    """Folder of compiled kernels: $WORLDPLAN_CACHE_DIR, else ~/.cache/worldplan/jit."""
    default = Path.home() / ".cache" / "worldplan" / "jit"
    return Path(os.environ.get("WORLDPLAN_CACHE_DIR", default))


def cache_max_bytes() -> int:
    """Size the cached libraries may take before the least recently used are deleted:
    $WORLDPLAN_CACHE_MAX_MB, default 2048."""
    return int(os.environ.get("WORLDPLAN_CACHE_MAX_MB", "2048")) * 2**20


@functools.cache
def cpu_identity() -> str:
    """What `-march=native` compiles for: the machine, and the CPU's model and flags."""
    lines = [platform.machine()]
    try:
        with open("/proc/cpuinfo") as info:
            for line in info:
                if line.startswith(("model name", "flags", "Features", "CPU part")):
                    lines.append(line.strip())
                elif not line.strip() and len(lines) > 1:
                    break  # the first processor is enough
    except OSError:
        lines.append(platform.processor())
    return "\n".join(lines)


def evict(keep: Path | None = None) -> int:
    """Delete the least recently used libraries until they fit in `cache_max_bytes` (never
    `keep`); returns how many went. A process that has one loaded keeps its mapping."""
    libraries = sorted(cache_dir().glob("*.so"), key=lambda path: path.stat().st_mtime)
    total, removed = sum(path.stat().st_size for path in libraries), 0
    for library in libraries:
        if total <= cache_max_bytes():
            break
        if library == keep:
            continue
        total -= library.stat().st_size
        library.unlink(missing_ok=True)
        removed += 1
    return removed


def jit_available() -> bool:
    """Whether kernels may be compiled: gcc is on the PATH and $WORLDPLAN_JIT is not "0"."""
    return os.environ.get("WORLDPLAN_JIT", "1") != "0" and shutil.which("gcc") is not None


_GENERATE = """
import os, sys
import casadi
name, folder = sys.argv[1], sys.argv[2]
generator = casadi.CodeGenerator(name + ".c", {"with_header": False})
generator.add(casadi.Function.load(os.path.join(folder, name + ".casadi")))
generator.generate(folder + os.sep)
"""


def jit_memory_bytes() -> int:
    """Address-space limit of each C generation and gcc child: $WORLDPLAN_JIT_MEMORY_MB,
    default 4096. A child past it fails, and the kernel stays interpreted."""
    return int(os.environ.get("WORLDPLAN_JIT_MEMORY_MB", "4096")) * 2**20


def _limited(command: list[str]) -> list[str]:
    """`command` run by a shell that first limits its memory and lifts its stack limit (gcc
    recurses deeply on large generated functions). A shell rather than `preexec_fn`, which
    is unsafe in a process with threads."""
    kib = jit_memory_bytes() // 1024
    return ["sh", "-c", f'ulimit -v {kib} && ulimit -s unlimited; exec "$@"', "sh", *command]


def remove_stale_partials() -> int:
    """Delete half-written libraries (`*.PID.tmp`) in the cache whose process is gone (a
    compiler killed with its server); returns how many."""
    removed = 0
    for partial in cache_dir().glob("*.tmp"):
        pid = partial.suffixes[-2].lstrip(".") if len(partial.suffixes) >= 2 else ""
        if pid.isdigit() and _alive(int(pid)):
            continue
        partial.unlink(missing_ok=True)
        removed += 1
    return removed


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def compile_function(
    function: ca.Function, flags: tuple[str, ...] = COMPILER_FLAGS, prelude: str = C_PRELUDE
) -> ca.Function | None:
    """Generate C for `function`, build it (or reuse the cached build) and load it; None if
    generation or the build failed (the log says why). Other `flags` and `prelude` are for
    benchmarks that measure what these cost."""
    name = function.name()
    with tempfile.TemporaryDirectory() as scratch:
        # C generation holds the GIL for up to seconds: it runs in a child process, so a
        # plan in this one never waits behind it.
        function.save(str(Path(scratch, f"{name}.casadi")))
        done = subprocess.run(
            _limited([sys.executable, "-c", _GENERATE, name, scratch]),
            capture_output=True,
            text=True,
            check=False,
        )
        if done.returncode != 0:
            log.warning("C generation of %s failed: %s", name, done.stderr[-2000:])
            return None
        generated = Path(scratch, f"{name}.c")
        source = prelude.encode() + generated.read_bytes()
        generated.write_bytes(source)
        key = source + " ".join(flags).encode() + cpu_identity().encode()
        digest = hashlib.sha256(key).hexdigest()
        library = cache_dir() / f"{name}-{digest[:20]}.so"
        library.parent.mkdir(parents=True, exist_ok=True)
        with _locked(_build_lock(digest)):  # this library is built once, others meanwhile
            for _ in range(2):  # once more if an eviction took it between build and load
                if not library.exists() and not _build(name, generated, library, flags):
                    return None
                with _locked(cache_dir() / ".lock"):  # loading and eviction never interleave
                    if library.exists():
                        library.touch()  # recently used
                        evict(keep=library)
                        return ca.external(name, str(library))
        return None


def _build_lock(digest: str) -> Path:
    """The lock file of a build: one of 16, by the key's first hex digit."""
    return cache_dir() / f".build-{digest[0]}.lock"


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    """An exclusive `flock` on `path` (created if missing) for the block."""
    with open(path, "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        yield


def _build(name: str, source: Path, library: Path, flags: tuple[str, ...]) -> bool:
    """gcc `source` into `library`, through a partial file that only a rename completes."""
    partial = library.with_suffix(f".{os.getpid()}.tmp")
    command = ["gcc", *flags, str(source), "-o", str(partial)]
    done = subprocess.run(_limited(command), capture_output=True, text=True, check=False)
    if done.returncode != 0:
        partial.unlink(missing_ok=True)
        log.warning("JIT of %s failed: %s", name, done.stderr[-2000:])
        return False
    partial.replace(library)
    return True


def compile_async(function: ca.Function) -> Future[ca.Function | None]:
    """Start (or join) the background compilation of `function`: every kernel of one
    Function shares one build, and the entry goes when the Function does."""
    key = id(function)
    with _compiled_lock:
        entry = _compiled.get(key)
        if entry is None or entry[0]() is not function:
            entry = (weakref.ref(function), _executor.submit(compile_function, function))
            _compiled[key] = entry
            weakref.finalize(function, _forget, key, entry[0])
        return entry[1]


def _forget(key: int, reference: weakref.ref) -> None:
    with _compiled_lock:
        if key in _compiled and _compiled[key][0] is reference:
            del _compiled[key]


class Kernel:
    """One CasADi Function with bound input and output arrays, owned by one thread at a time."""

    def __init__(self, function: ca.Function, jit: bool = False) -> None:
        self.function = function
        self.inputs: list[NDArray[np.float64]] = []
        self.outputs: list[NDArray[np.float64]] = []
        self._future = compile_async(function) if jit and jit_available() else None
        self.compiled = False
        self._failed = False
        self.index = {function.name_in(i): i for i in range(function.n_in())}
        """Input positions by name (`Function.index_in`), read once from the graph."""
        self.index_out = {function.name_out(i): i for i in range(function.n_out())}
        """Output positions by name."""
        self._bind(function)

    def _bind(self, function: ca.Function) -> None:
        buffer, trigger = function.buffer()
        inputs = [np.zeros(function.size_in(i), order="F") for i in range(function.n_in())]
        outputs = [np.zeros(function.size_out(i), order="F") for i in range(function.n_out())]
        for i, array in enumerate(inputs):
            if self.inputs:
                array[...] = self.inputs[i]
            if array.size:  # an empty input stays unbound; CasADi reads it as empty
                buffer.set_arg(i, memoryview(array.reshape(-1, order="F")))
        for i, array in enumerate(outputs):
            if array.size:
                buffer.set_res(i, memoryview(array.reshape(-1, order="F")))
        self._buffer, self._trigger = buffer, trigger
        self.inputs, self.outputs = inputs, outputs
        self._flat = [array.reshape(-1, order="F") for array in inputs]  # views

    @property
    def ready(self) -> bool:
        """Whether the compiled Function is in use or built and waiting to be swapped in."""
        future = self._future
        return self.compiled or (
            future is not None and future.done() and future.result() is not None
        )

    @property
    def failed(self) -> bool:
        """Whether its compilation failed (over the memory limit, say): it runs the
        interpreted graph for good."""
        future = self._future
        return self._failed or (future is not None and future.done() and future.result() is None)

    @property
    def pending(self) -> bool:
        """Whether a compilation is still running (the results stay what they are when it
        lands; only the speed changes)."""
        return self._future is not None and not self._future.done()

    def refresh(self) -> bool:
        """Swap in the compiled Function if it is ready (rebinds `inputs` and `outputs`, and
        says so: True; the bound values are copied across)."""
        if self._future is not None and self._future.done():
            compiled = self._future.result()
            self._future = None
            if compiled is not None:
                self._bind(compiled)
                self.compiled = True
                return True
            self._failed = True
        return False

    def wait_compiled(self, timeout: float | None = None) -> bool:
        """Block until the compiled version is in use (for benchmarks); False if none comes."""
        if self._future is not None:
            self._future.result(timeout)
        self.refresh()
        return self.compiled

    def set(self, index: int, value: ArrayLike) -> None:
        """Copy `value` into input `index` (any array with the input's number of elements)."""
        flat = value.ravel(order="F") if isinstance(value, np.ndarray) else np.ravel(value, "F")
        self._flat[index][:] = flat

    def set_named(self, values: dict[str, ArrayLike]) -> None:
        """Copy each value into the input of that name; names the Function lacks are skipped."""
        index = self.index
        for name, value in values.items():
            position = index.get(name)
            if position is not None:
                self.set(position, value)

    def __call__(self, *values: ArrayLike | None) -> list[NDArray[np.float64]]:
        """Set the inputs given (None keeps the bound value), evaluate, return the outputs.

        The outputs are the kernel's own arrays: copy what must outlive the next call.
        """
        self.refresh()
        for index, value in enumerate(values):
            if value is not None:
                self.set(index, value)
        self._trigger()
        return self.outputs

    def trigger(self) -> None:
        """Evaluate on the bound inputs as they are (no refresh: array references stay valid)."""
        self._trigger()
