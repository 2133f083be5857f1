"""The decorators every compiled function of the package uses.

- cache: compiled once per machine, loaded from the cache afterwards, stamped with a hash
  of every compiled source (esekf.kernel.cache), so an edit to any of them recompiles all;
  off if that stamp cannot be installed (a cache that may be stale is worse than none).
- _nrt=False: no reference counting. Kernel functions never allocate; they take arrays
  the Python side allocated. Without this, every array passed between the small step
  functions costs atomic increments and decrements, which made the filter several times
  slower than its arithmetic.
- error_model="numpy": a division by zero gives inf/NaN (which the kernel guards against)
  instead of raising through the Python machinery.
- forceinline=True: LLVM's alwaysinline. The step functions are called once or twice
  per sample each; left to its heuristics LLVM kept them as calls, and passing array
  structs by value to each cost more than the arithmetic inside.
- fastmath={"contract"}: only the fusion of a multiply and an add into one FMA (one
  rounding instead of two; no reassociation, no assumptions about NaN or inf, which the
  kernel tests for). About 10 % faster. Fusion choices depend on the surrounding code, so
  every run goes through the one compiled loop (esekf.kernel.loop.run_log) to stay
  bit-identical.

``entry`` is the same without forceinline and with nogil=True, for the loops Python calls
(batches run them on threads). ``compiled(**options)`` is plain ``njit`` with the cache,
for the compiled code outside the kernel (smoother, mag_delay).
"""

from numba import njit

from esekf.kernel.cache import install

CACHE = install()


def compiled(**options):
    """``numba.njit(**options)`` with the package's cache."""
    return njit(cache=CACHE, **options)


kernel = compiled(_nrt=False, error_model="numpy", forceinline=True, fastmath={"contract"})
entry = compiled(_nrt=False, error_model="numpy", fastmath={"contract"}, nogil=True)
