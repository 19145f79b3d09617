"""The numba runtime under the CPU Nash kernels: availability, compilation, launches, intrinsics.

- :data:`AVAILABLE`, :func:`require_numba`, :data:`njit` and :data:`prange` (no-op stand-ins
  where numba does not import, so the kernel module still imports).
- :func:`compile_serial_and_parallel`: a kernel compiled twice, serial and ``parallel=True``; the
  parallel one is a renamed twin (:func:`parallel_twin`) so that the two have their own disk-cache
  entries.
- :func:`launch`: runs a kernel, serial or on some numba threads, under one process-wide lock,
  and restores the caller's torch and numba thread counts; :func:`num_chunks` splits a launch's
  games into chunks that each own their workspaces.
- :data:`maxnum`, :data:`minnum`, :data:`add_reassoc`: LLVM float intrinsics that let numba's
  loop vectoriser turn reductions into SIMD code.

How many threads a call gets is the backend's policy
(:data:`marl_manip.nash.numba_backend.PARALLEL_MIN_GAMES`). numba keys a kernel's disk cache by
the kernel's own source file: after editing an intrinsic here, delete the ``*.nbi``/``*.nbc``
files under ``marl_manip/nash/__pycache__`` so that the kernels are recompiled with it.
"""

from __future__ import annotations

import threading
import types

import torch

try:  # numba ships with quantecon; it is optional for this package.
    import llvmlite.ir
    import numba
    import numba.extending

    AVAILABLE = True
except ImportError:  # pragma: no cover - exercised only where numba is missing
    numba = None
    AVAILABLE = False


def require_numba() -> None:
    """Raises a RuntimeError naming the torch backend when numba is not installed."""
    if not AVAILABLE:
        raise RuntimeError("the numba backend needs numba installed; use backend='torch'")


if AVAILABLE:
    njit = numba.njit
    prange = numba.prange
else:  # pragma: no cover

    def njit(*args, **kwargs):
        return lambda f: f

    prange = range


# numba's "workqueue" threading layer (its fallback where OpenMP and TBB do not load) must not run
# two parallel kernels at once (e.g. from two collector threads), and launch sets numba's thread
# count, so every kernel launch holds this lock.
_LAUNCH_LOCK = threading.Lock()


def launch(serial, parallel, threads: int, *args) -> None:
    """Run ``serial(*args)``, or ``parallel(*args)`` on ``threads`` numba threads.

    numba's OpenMP threading layer can reset the process's OpenMP thread count (which is torch's
    ``torch.get_num_threads()``) when it starts; the caller's torch and numba thread counts are
    restored.
    """
    with _LAUNCH_LOCK:
        if threads == 1:
            serial(*args)
            return
        torch_threads, numba_threads = torch.get_num_threads(), numba.get_num_threads()
        numba.set_num_threads(threads)
        try:
            parallel(*args)
        finally:
            numba.set_num_threads(numba_threads)
            if torch.get_num_threads() != torch_threads:
                torch.set_num_threads(torch_threads)


def num_chunks(num_games: int, threads: int) -> int:
    """Chunks of games (each with its own workspaces) for a launch on ``threads`` threads."""
    return min(num_games, 8 * threads) if threads > 1 else 1


def parallel_twin(py_func):
    """A copy of ``py_func`` under another name, for its ``parallel=True`` compilation: numba's
    disk cache is keyed by the function's name and line, not by its options, so a serial and a
    parallel compilation of one function would load each other's code."""
    twin = types.FunctionType(
        py_func.__code__,
        py_func.__globals__,
        py_func.__name__ + "_parallel",
        py_func.__defaults__,
        py_func.__closure__,
    )
    twin.__qualname__ = py_func.__qualname__ + "_parallel"
    twin.__doc__ = py_func.__doc__
    return twin


def compile_serial_and_parallel(py_func):
    """``(serial, parallel)`` dispatchers of a kernel whose outer loop is a ``prange``, both cached
    on disk under their own names (see :func:`parallel_twin`)."""
    serial = njit(cache=True)(py_func)
    parallel = njit(cache=True, parallel=True)(parallel_twin(py_func))
    return serial, parallel


def _llvm_binary_intrinsic(name: str | None):
    """A numba function ``f(x, y)`` on two floats of one type.

    ``name`` is an LLVM min/max intrinsic (``"llvm.maxnum"``), called with the ``nnan`` and
    ``nsz`` flags: on a NaN argument its result is undefined, so the kernels use a min/max only
    after the payoff sum of the same pass has shown the game's payoffs finite. With
    ``name=None``, ``f`` adds with the ``reassoc`` flag. Both let the loop vectoriser turn a
    reduction into SIMD code without fast-math on the rest of the loop (numba's ``max``
    compiles to a NaN-aware branch that is not vectorised; maxnum without ``nnan`` becomes a
    compare-and-blend per element; ~2x slower each, measured).
    """

    @numba.extending.intrinsic
    def call(typingctx, x, y):
        if not (isinstance(x, numba.types.Float) and x == y):
            return None

        def codegen(context, builder, signature, args):
            if name is None:
                return builder.fadd(*args, flags=("reassoc",))
            ty = context.get_value_type(x)
            fnty = llvmlite.ir.FunctionType(ty, [ty, ty])
            fn = builder.module.declare_intrinsic(name, [ty], fnty)
            return builder.call(fn, args, fastmath=("nnan", "nsz"))

        return x(x, y), codegen

    return call


if AVAILABLE:
    maxnum = _llvm_binary_intrinsic("llvm.maxnum")
    minnum = _llvm_binary_intrinsic("llvm.minnum")
    add_reassoc = _llvm_binary_intrinsic(None)
