"""The numeric environment a result was computed in, and the bit-reproducible (deterministic) mode.

Which machine code a run executes decides the last bits of its floats: torch's CPU capability (the ATen kernels,
chosen from ``ATEN_CPU_CAPABILITY`` and the CPU when torch is imported), the code path of MKL (torch's BLAS and
vector maths) and of OpenBLAS (numpy's and scipy's, chosen from the CPU when the library loads), numpy's own SIMD
loops (chosen when numpy is imported), glibc's libm variants (with or without FMA, chosen when the process starts),
the NMPC's generated C (compiled for this CPU) and the thread counts. :func:`numeric_environment` records them for
every manifest.

The deterministic mode (``NDP_DETERMINISTIC=1``, or ``--deterministic`` on ``ndp train`` and ``ndp demo``) pins every
one of them to the x86-64 baseline, so that the same inputs, options and seed give the same bits on any x86-64
machine with the same library versions: ATen's ``default`` kernels, MKL's ``COMPATIBLE`` branch, OpenBLAS's
``Nehalem`` kernels, numpy without its dispatched SIMD loops, glibc's libm without its FMA variants, one thread,
string hashing with seed 0, the NMPC compiled without ``-march=native`` or FMA contraction, and torch's
deterministic algorithms on the CPU. The switches are environment variables that the libraries read when they
load, so they must be in place before numpy and torch are imported (``ndp_cli`` applies them on import; the
``ndp`` command starts itself again with them where its process began without them). A process that loaded
torch before the switch trains in fresh worker processes instead.
"""

from __future__ import annotations

import functools
import importlib.metadata
import os
import platform
import re
import sys
from typing import Any

DETERMINISTIC_VARIABLE = "NDP_DETERMINISTIC"
# Set by the ndp command in the process it starts again with the pinned environment (it re-executes at most once).
_REEXEC_MARK = "NDP_DETERMINISTIC_REEXEC"
# What torch reports (torch.backends.cpu.get_cpu_capability()) when its kernels are pinned.
PINNED_TORCH_CAPABILITY = "DEFAULT"
THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
CODE_PATH_VARIABLES = ("ATEN_CPU_CAPABILITY", "MKL_CBWR", "OPENBLAS_CORETYPE", "NPY_DISABLE_CPU_FEATURES",
                       "GLIBC_TUNABLES", "PYTHONHASHSEED")
# glibc's libm picks FMA (or AMD's FMA4) variants of exp, log, pow, sin, ... where the CPU has them; they round
# differently in the last bit from the baseline ones.
_LIBM_MASK = "glibc.cpu.hwcaps=-AVX2,-FMA,-FMA4"
LIBRARIES = ("numpy", "scipy", "torch", "casadi", "pandas", "pyarrow")
_X86 = ("x86_64", "amd64", "i386", "i686")

_TRUE = ("1", "true", "yes", "on")
_FALSE = ("", "0", "false", "no", "off")

# The environment as this process began (as far as ndp_cli first saw it): which switches a library read at load.
_STARTED_WITH = {name: os.environ.get(name) for name in (*CODE_PATH_VARIABLES, *THREAD_VARIABLES, _REEXEC_MARK)}
_state: dict[str, Any] = {"on": False, "loaded_before": ()}


def _numpy_dispatch_names() -> str:
    """numpy's dispatched SIMD targets above its x86-64 baseline (read from its version: numpy is not imported)."""
    try:
        major, minor = (int(p) for p in importlib.metadata.version("numpy").split(".")[:2])
    except (importlib.metadata.PackageNotFoundError, ValueError):
        major, minor = 2, 4
    if (major, minor) >= (2, 4):  # grouped as microarchitecture levels; X86_V2 is the baseline
        return "X86_V3 X86_V4 AVX512_ICL AVX512_SPR"
    return "AVX F16C FMA3 AVX2 AVX512F AVX512CD AVX512_KNL AVX512_KNM AVX512_SKX AVX512_CLX AVX512_CNL AVX512_ICL " \
           "AVX512_SPR"


def _with_libm_mask(current: str | None) -> str:
    if current and _LIBM_MASK in current.split(":"):
        return current
    return f"{current}:{_LIBM_MASK}" if current else _LIBM_MASK


def pinned_environment() -> dict[str, str]:
    """The environment variables of the deterministic mode, for this machine's architecture."""
    env = {"ATEN_CPU_CAPABILITY": "default", "PYTHONHASHSEED": "0", **{name: "1" for name in THREAD_VARIABLES}}
    if platform.machine().lower() in _X86:
        env |= {
            "MKL_CBWR": "COMPATIBLE",
            "OPENBLAS_CORETYPE": "Nehalem",  # x86-64-v2, numpy's own baseline
            "NPY_DISABLE_CPU_FEATURES": _numpy_dispatch_names(),
            "GLIBC_TUNABLES": _with_libm_mask(os.environ.get("GLIBC_TUNABLES")),
        }
    return env


def switch_value(raw: str | None) -> bool:
    """``NDP_DETERMINISTIC``'s value as a bool; a value that is neither on nor off is refused."""
    from ndp_cli.errors import NdpError

    text = (raw or "").strip().lower()
    if text in _TRUE:
        return True
    if text in _FALSE:
        return False
    raise NdpError(f"environment variable {DETERMINISTIC_VARIABLE}={raw!r}: expected 1 (on) or 0 (off)")


def deterministic() -> bool:
    """True when the deterministic mode is on in this process (the switch, or :func:`enable_deterministic`)."""
    return _state["on"]


def enable_deterministic() -> None:
    """Turn the deterministic mode on for this process and every process it starts.

    The pinned variables reach numpy and torch only when they load after this call; which of them had
    loaded before is recorded (see :func:`pinned_here`).
    """
    if _state["on"]:
        return
    _state["loaded_before"] = tuple(name for name in ("numpy", "torch") if name in sys.modules)
    os.environ.update(pinned_environment())
    os.environ[DETERMINISTIC_VARIABLE] = "1"
    _state["on"] = True


def pin_from_environment() -> None:
    """Apply ``NDP_DETERMINISTIC=1`` (called when ``ndp_cli`` is imported; a bad value is left to the CLI)."""
    raw = os.environ.get(DETERMINISTIC_VARIABLE)
    if raw is not None and raw.strip().lower() in _TRUE:
        enable_deterministic()


def _started_pinned(name: str, value: str) -> bool:
    started = _STARTED_WITH.get(name)
    if name == "GLIBC_TUNABLES":
        return bool(started) and _LIBM_MASK in started.split(":")
    return started == value


def process_started_pinned() -> bool:
    """True when this process began with every pinned variable in place (what only a process start can set)."""
    return all(_started_pinned(name, value) for name, value in pinned_environment().items())


def torch_pinned() -> bool:
    """True when torch runs (or, not yet imported, will run) the pinned kernels in this process."""
    if "torch" not in sys.modules:
        return os.environ.get("ATEN_CPU_CAPABILITY") == "default"
    import torch

    return torch.backends.cpu.get_cpu_capability() == PINNED_TORCH_CAPABILITY


def pinned_here() -> dict[str, bool]:
    """Which parts of the deterministic mode are in effect in this process itself (its children get them all)."""
    if not _state["on"]:
        return {}
    before = _state["loaded_before"]
    env = pinned_environment()
    return {
        "torch_kernels": torch_pinned(),
        "numpy_simd_and_blas": "numpy" not in before,
        "libm": _started_pinned("GLIBC_TUNABLES", env.get("GLIBC_TUNABLES", "")) if "GLIBC_TUNABLES" in env
        else False,
        "string_hashing": _started_pinned("PYTHONHASHSEED", "0"),
    }


def configure_torch() -> None:
    """In the deterministic mode: torch on one thread with its deterministic algorithms; refuse unpinned kernels."""
    if not _state["on"]:
        return
    import torch

    from ndp_cli.errors import NdpError

    if torch.backends.cpu.get_cpu_capability() != PINNED_TORCH_CAPABILITY:
        raise NdpError(
            f"the deterministic mode needs torch's {PINNED_TORCH_CAPABILITY} CPU kernels, but torch was imported "
            f"with {torch.backends.cpu.get_cpu_capability()} before the mode was switched on; set "
            f"{DETERMINISTIC_VARIABLE}=1 before the process starts (or import ndp_cli before torch)"
        )
    torch.set_num_threads(1)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:
        pass  # only settable before torch's first parallel work; the inter-op pool runs no arithmetic here
    torch.use_deterministic_algorithms(True)


# --- the ndp command starts itself again in the pinned environment ----------------------------------------------


def reexec_argv(argv: list[str]) -> list[str] | None:
    """The command line that starts this ``ndp`` again with the pinned environment, or None when none is needed.

    Needed when the mode is asked for (``--deterministic`` before any ``--``, or the switch) and the process did
    not begin with the pinned variables; never twice.
    """
    asked = "--deterministic" in argv[1: argv.index("--") if "--" in argv else len(argv)]
    if not (asked or _state["on"]) or process_started_pinned() or _STARTED_WITH.get(_REEXEC_MARK):
        return None
    script = argv[0] if argv else ""
    if script.endswith("__main__.py") or not os.path.isfile(script):
        return [sys.executable, "-m", "ndp_cli", *argv[1:]]
    return [sys.executable, script, *argv[1:]]


def reexec_if_needed(argv: list[str]) -> None:
    """Replace this process by ``ndp`` in the pinned environment where :func:`reexec_argv` says so."""
    command = reexec_argv(argv)
    if command is None:
        return
    env = dict(os.environ) | pinned_environment() | {DETERMINISTIC_VARIABLE: "1", _REEXEC_MARK: "1"}
    sys.stdout.flush()
    sys.stderr.flush()
    os.execve(sys.executable, command, env)


# --- the record ---------------------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=1)
def _static_environment() -> dict[str, Any]:
    """What does not change while the process runs: the CPU, the OS, Python, library versions and builds."""
    import numpy as np

    versions = {}
    for name in LIBRARIES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = None
    libc, libc_version = platform.libc_ver()
    build = np.show_config(mode="dicts")
    deps = build.get("Build Dependencies", {})
    simd = build.get("SIMD Extensions", {})
    return {
        "cpu": {"model": _cpu_model(), "machine": platform.machine(), "logical_cpus": os.cpu_count()},
        "os": {"system": platform.system(), "release": platform.release(), "libc": f"{libc} {libc_version}".strip()},
        "python": {"version": platform.python_version(), "implementation": platform.python_implementation()},
        "libraries": versions,
        "numpy": {
            "blas": _blas_entry(deps.get("blas", {})),
            "lapack": _blas_entry(deps.get("lapack", {})),
            "simd_baseline": list(simd.get("baseline", [])),
            "simd_found": list(simd.get("found", [])),
        },
        "scipy": _scipy_build(),
    }


@functools.lru_cache(maxsize=1)
def _torch_static() -> dict[str, Any]:
    return _torch_build()


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith(("model name", "Model", "cpu model")):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass  # not Linux: the platform's own name below
    return platform.processor() or "unknown"


def _blas_entry(dep: dict[str, Any]) -> dict[str, Any]:
    return {k: dep.get(k) for k in ("name", "version", "openblas configuration") if k in dep}


def _scipy_build() -> dict[str, Any]:
    import scipy

    deps = scipy.show_config(mode="dicts").get("Build Dependencies", {})
    return {"blas": _blas_entry(deps.get("blas", {})), "lapack": _blas_entry(deps.get("lapack", {}))}


def _torch_build() -> dict[str, Any]:
    import torch

    text = torch.__config__.show()
    settings = dict(re.findall(r"(\w+)=([^,\s]*)", text))
    lines = [line.strip(" -") for line in text.splitlines()]
    return {
        "blas": settings.get("BLAS_INFO"),
        "lapack": settings.get("LAPACK_INFO"),
        "mkl": next((line for line in lines if "Math Kernel Library" in line), None),
        "mkldnn": next((line for line in lines if "MKL-DNN" in line or "oneDNN" in line), None),
        "openmp": next((line for line in lines if line.startswith("OpenMP")), None),
        "parallel_backend": next((line.split(":", 1)[1].strip() for line in torch.__config__.parallel_info()
                                  .splitlines() if line.startswith("ATen parallel backend")), None),
    }


def _numpy_dispatch_active() -> list[str] | None:
    """The dispatched SIMD targets numpy runs (those this CPU has and NPY_DISABLE_CPU_FEATURES leaves on)."""
    import numpy as np

    umath = getattr(getattr(np, "_core", None), "_multiarray_umath", None)
    if umath is None or not hasattr(umath, "__cpu_dispatch__"):
        return None  # a numpy that does not say
    features = umath.__cpu_features__
    return [name for name in umath.__cpu_dispatch__ if features.get(name)]


def _openblas_runtime() -> list[dict[str, Any]]:
    """Every OpenBLAS loaded into this process, with the kernels it chose (its core) and its threads."""
    import ctypes

    try:
        with open("/proc/self/maps", encoding="utf-8") as fh:
            paths = sorted({line.split()[-1] for line in fh if "openblas" in line.lower() and ".so" in line})
    except OSError:
        return []
    found = []
    for path in paths:
        lib = ctypes.CDLL(path)
        entry: dict[str, Any] = {"library": os.path.basename(path)}
        for key, stem, restype in (("core", "get_corename", ctypes.c_char_p), ("config", "get_config", ctypes.c_char_p),
                                   ("threads", "get_num_threads", ctypes.c_int)):
            for prefix in ("openblas_", "scipy_openblas_"):
                fn = next((getattr(lib, prefix + stem + suffix) for suffix in ("", "64_")
                           if hasattr(lib, prefix + stem + suffix)), None)
                if fn is not None:
                    fn.restype, fn.argtypes = restype, []
                    value = fn()
                    entry[key] = value.decode() if isinstance(value, bytes) else value
                    break
        found.append(entry)
    return found


def numeric_environment() -> dict[str, Any]:
    """The numeric environment of this process, for a manifest (JSON-ready).

    The CPU, the OS and Python; numpy's, scipy's and torch's BLAS and LAPACK and the code paths they chose
    (torch's CPU capability, every loaded OpenBLAS's core); the thread counts and the variables that pin them;
    the library versions; and the deterministic mode. Never an input of a content hash: it describes where a
    result was computed, not what was computed.

    torch is described only where this process loaded it: one that never imported it computed nothing with it
    (its version is still under ``libraries``), and importing it only to describe it costs about 2 s.
    """
    record = {key: (dict(value) if isinstance(value, dict) else value) for key, value in _static_environment().items()}
    torch = sys.modules.get("torch")
    if torch is None:
        record["torch"] = {"loaded": False}
    else:
        record["torch"] = {"loaded": True} | _torch_static() | {
            "cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "intra_op_threads": torch.get_num_threads(),
            "interop_threads": torch.get_num_interop_threads(),
            "deterministic_algorithms": torch.are_deterministic_algorithms_enabled(),
        }
    record["numpy"] = dict(record["numpy"]) | {"simd_dispatch_active": _numpy_dispatch_active()}
    record["openblas_runtime"] = _openblas_runtime()
    record["environment"] = {name: os.environ.get(name) for name in (*THREAD_VARIABLES, *CODE_PATH_VARIABLES)}
    record["deterministic"] = {"on": _state["on"]} | ({"pinned_in_this_process": pinned_here()} if _state["on"] else {})
    return record
