"""CasADi functions compiled to a shared library and called through ctypes with fixed buffers.

``compile_functions`` writes the C code of a set of CasADi functions, compiles
it with ``gcc -O3 -march=native`` (plain ``-O3`` where that fails; in the deterministic mode of
:mod:`ndp_cli.numerics` ``-O3 -ffp-contract=off`` for the baseline CPU) into a
shared library kept in a user cache folder (``$NDP_CACHE_DIR`` or
``$XDG_CACHE_HOME/ndp`` or ``~/.cache/ndp``) under the hash of the C source,
the compiler, the host CPU and an optional ``key_extra`` text (what the
functions were built from, e.g. the model's effects), and returns one :class:`BoundFunction` per
function. A bound function owns numpy buffers for every input and output (C-ordered
``(cols, rows)``, which is CasADi's column-major ``rows x cols``): fill the
inputs in place, call it, read the outputs; no allocation or conversion on the
way. Without a C compiler, :class:`BoundFunction` evaluates the CasADi function
in its virtual machine behind the same interface (slower, same numbers).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

_REAL_P = ctypes.POINTER(ctypes.c_double)
_LIBRARIES: dict[tuple, tuple[list, Path]] = {}  # this process's compiled function sets: (the functions, library)


def cache_dir() -> Path:
    base = os.environ.get("NDP_CACHE_DIR")
    if base:
        return Path(base) / "nmpc"
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "ndp" / "nmpc"


def _buffer(sp: ca.Sparsity) -> np.ndarray:
    if not sp.is_dense():
        raise ValueError(f"only dense inputs and outputs are supported, got {sp.dim()}")
    return np.zeros((sp.size2(), sp.size1()))


class BoundFunction:
    """A CasADi function with its own input/output buffers, compiled or interpreted."""

    def __init__(self, function: ca.Function, library: ctypes.CDLL | None = None, library_path: Path | None = None):
        self.function = function
        self.name = function.name()
        self.compiled = library is not None
        self.library = library  # the shared library, with any hand-written C compiled beside the functions
        self.library_path = library_path  # the cached shared library (None: evaluated in CasADi's VM)
        self.inputs = {function.name_in(i): _buffer(function.sparsity_in(i)) for i in range(function.n_in())}
        self.outputs = {function.name_out(i): _buffer(function.sparsity_out(i)) for i in range(function.n_out())}
        self._in_list = list(self.inputs.values())
        self._out_list = list(self.outputs.values())
        if library is None:
            return
        sz = [ctypes.c_longlong() for _ in range(4)]
        getattr(library, f"{self.name}_work")(*[ctypes.byref(s) for s in sz])
        n_arg, n_res, n_iw, n_w = (int(s.value) for s in sz)
        self._arg = (_REAL_P * max(n_arg, 1))()
        self._res = (_REAL_P * max(n_res, 1))()
        for i, buf in enumerate(self._in_list):
            self._arg[i] = buf.ctypes.data_as(_REAL_P)
        for i, buf in enumerate(self._out_list):
            self._res[i] = buf.ctypes.data_as(_REAL_P)
        self._iw = (ctypes.c_longlong * max(n_iw, 1))()
        self._w = (ctypes.c_double * max(n_w, 1))()
        self._fn = getattr(library, self.name)
        self._fn.restype = ctypes.c_int
        self._fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
        self._ptrs = (
            ctypes.addressof(self._arg),
            ctypes.addressof(self._res),
            ctypes.addressof(self._iw),
            ctypes.addressof(self._w),
            0,
        )

    def c_pointers(self) -> tuple[int, int, int, int, int]:
        """Addresses of the compiled function and of its ``arg``, ``res``, ``iw`` and ``w`` vectors (for C callers)."""
        if not self.compiled:
            raise ValueError(f"{self.name} is not compiled")
        return (ctypes.cast(self._fn, ctypes.c_void_p).value, *self._ptrs[:4])

    def bind_input(self, name: str, array: np.ndarray) -> None:
        """Read input ``name`` from ``array`` (same shape, C-ordered float64) instead of its own buffer."""
        own = self.inputs[name]
        if array.shape != own.shape or array.dtype != np.float64 or not array.flags.c_contiguous:
            raise ValueError(f"{self.name}: input {name} needs a C-ordered float64 array of shape {own.shape}")
        index = list(self.inputs).index(name)
        self.inputs[name] = array
        self._in_list[index] = array
        if self.compiled:
            self._arg[index] = array.ctypes.data_as(_REAL_P)

    def __call__(self) -> int:
        """Evaluate on the current input buffers into the output buffers; returns the C status (0 = ok)."""
        if self.compiled:
            return int(self._fn(*self._ptrs))
        out = self.function.call([ca.DM(b.T) for b in self._in_list])
        for buf, val in zip(self._out_list, out, strict=True):
            buf[...] = np.asarray(val).T
        return 0


def _compiler() -> str | None:
    for name in (os.environ.get("CC"), "gcc", "cc"):
        if name and shutil.which(name):
            return name
    return None


def _host_signature() -> str:
    """What the machine code is built for: ``-march=native`` output only runs on the same kind of CPU."""
    text = platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith(("model name", "flags")):
                    text += line
                if line.strip() == "":
                    break
    except OSError:
        text += platform.processor()
    return text


_FLAG_SETS = (["-O3", "-march=native"], ["-O3"])
# The deterministic mode (ndp_cli.numerics): baseline instructions and no fused multiply-adds, the same bits anywhere.
_PORTABLE_FLAGS = (["-O3", "-ffp-contract=off"],)


def _flag_sets() -> tuple[list[str], ...]:
    from ndp_cli import numerics

    return _PORTABLE_FLAGS if numerics.deterministic() else _FLAG_SETS


def _flags_key() -> bytes:
    """The flags' part of the cache key (none for the default flags, whose libraries the cache already holds)."""
    flags = _flag_sets()
    return b"" if flags is _FLAG_SETS else repr(flags).encode()


def _generate(functions: list[ca.Function], prefix: str, folder: str) -> Path:
    gen = ca.CodeGenerator(f"{prefix}.c", {"with_header": False, "casadi_int": "long long int"})
    for f in functions:
        gen.add(f)
    return Path(gen.generate(folder + os.sep))


def _target(source: bytes, cc: str, prefix: str, key_extra: str, extra_sources: tuple[Path, ...] = ()) -> Path:
    source += b"".join(p.read_bytes() for p in extra_sources)
    key = hashlib.sha256(source + cc.encode() + ca.__version__.encode() + _host_signature().encode()
                         + key_extra.encode() + _flags_key())
    return cache_dir() / f"{prefix}_{key.hexdigest()[:20]}.so"


def library_path(functions: list[ca.Function], prefix: str, key_extra: str = "",
                 extra_sources: tuple[Path, ...] = ()) -> Path | None:
    """Where :func:`compile_functions` keeps (or would keep) the library of ``functions`` (None: no compiler)."""
    cc = _compiler()
    if cc is None:
        return None
    with tempfile.TemporaryDirectory(prefix="ndp_cg_") as tmp:
        return _target(_generate(functions, prefix, tmp).read_bytes(), cc, prefix, key_extra, extra_sources)


def compile_functions(functions: list[ca.Function], prefix: str, use_c: bool = True,
                      key_extra: str = "", extra_sources: tuple[Path, ...] = ()) -> dict[str, BoundFunction]:
    """Bound functions for ``functions``, compiled once per distinct C source (and ``key_extra``), cached on disk.

    ``extra_sources``: hand-written C files compiled into the same library, each its own translation unit
    (the generated code compiles exactly as without them); reach them through ``BoundFunction.library``.
    """
    cc = _compiler() if use_c else None
    if cc is None:
        return {f.name(): BoundFunction(f) for f in functions}
    # The same function objects (a model built once per process, :func:`ndp_cli.control.nmpc.nmpc_functions`) give
    # the same C source: its library is found without generating the source again.
    seen_key = (tuple(id(f) for f in functions), prefix, cc, key_extra, tuple(map(str, extra_sources)), _flags_key(),
                str(cache_dir()))
    seen = _LIBRARIES.get(seen_key)
    if seen is not None and all(a is b for a, b in zip(seen[0], functions, strict=True)) and seen[1].exists():
        library = ctypes.CDLL(str(seen[1]))
        return {f.name(): BoundFunction(f, library, seen[1]) for f in functions}
    with tempfile.TemporaryDirectory(prefix="ndp_cg_") as tmp:
        src_path = _generate(functions, prefix, tmp)
        target = _target(src_path.read_bytes(), cc, prefix, key_extra, extra_sources)
        if not target.exists():
            target.parent.mkdir(parents=True, exist_ok=True)
            partial = target.with_name(f".{target.name}.{os.getpid()}.tmp")
            for flags in _flag_sets():
                cmd = [cc, *flags, "-fPIC", "-shared", "-fno-math-errno", str(src_path), *map(str, extra_sources),
                       "-o", str(partial), "-lm"]
                try:
                    subprocess.run(cmd, check=True, capture_output=True)
                    break
                except (OSError, subprocess.CalledProcessError):
                    partial.unlink(missing_ok=True)
            else:
                return {f.name(): BoundFunction(f) for f in functions}
            os.replace(partial, target)
    library = ctypes.CDLL(str(target))
    _LIBRARIES[seen_key] = (list(functions), target)  # the functions held, so that their ids stay theirs
    return {f.name(): BoundFunction(f, library, target) for f in functions}
