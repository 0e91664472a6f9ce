"""The plan's kernel as it was built before compiled and interpreted kernels agreed bit for bit:
CasADi's own tanh in the graph, an exp-based tanh swapped in for it in the C, and gcc free to
fuse multiply-adds. Timed beside the kernel of today in `worldplan bench engine`, to show what
the agreement costs; nothing outside the bench builds it."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import casadi as ca

from worldplan.models import kernel, networks
from worldplan.models.chain import model_chain
from worldplan.models.kernel import Kernel
from worldplan.models.model_graph import model_graph

FLAGS = tuple(flag for flag in kernel.COMPILER_FLAGS if flag != "-ffp-contract=off")
"""The compiler flags of before: gcc's default, -ffp-contract=fast, fuses a*b + c."""
PRELUDE = """\
#include <math.h>
__attribute__((noinline)) static double worldplan_tanh(double x) {
  if (x > 20) return 1.0;
  if (x < -20) return -1.0;
  double e = exp(2 * x);
  return (e - 1) / (e + 1);
}
#define tanh worldplan_tanh
"""
"""The C tanh of before: from exp, within 3.4e-16 of the C library's, which the
interpreter calls."""


@contextlib.contextmanager
def libm_tanh() -> Iterator[None]:
    """Graphs built inside use CasADi's tanh. The shared graph caches are set aside for the
    block and put back after it, so that no graph of today's is reused inside, and none of
    these is found outside."""
    today = networks.ACTIVATIONS["tanh"]
    caches = (model_graph.cache, model_chain.cache)
    saved = [dict(cache.items()) for cache in caches]  # strong references meanwhile
    networks.ACTIVATIONS["tanh"] = networks.Activation(ca.tanh, lambda z: 1 - ca.tanh(z) ** 2)
    for cache in caches:
        cache.clear()
    try:
        yield
    finally:
        networks.ACTIVATIONS["tanh"] = today
        for cache, entries in zip(caches, saved, strict=True):
            cache.clear()
            cache.update(entries)


def contracted(today: Kernel, before: ca.Function) -> Kernel | None:
    """`before` (the same Function as `today`'s, built inside `libm_tanh`) compiled the old
    way, bound to a copy of `today`'s inputs; None if it does not build."""
    compiled = kernel.compile_function(before, FLAGS, PRELUDE)
    if compiled is None:
        return None
    old = Kernel(compiled)
    for index, values in enumerate(today.inputs):
        old.set(index, values)
    return old
