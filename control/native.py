"""Compile CasADi Functions to native code, once per machine (an opt-in speed-up).

CasADi evaluates an ``SXFunction`` in its virtual machine, one instruction at a time. The
controller's problem function (kinematics, Jacobians and every task of every level: ~31,000
instructions for the dual-arm harvesting hierarchy) takes ~110 µs per call there and ~20 µs as
C compiled with ``-O1`` (measured on the 2-core CI machine; ``harvest-sim bench`` and
``tools/bench_hqp.py`` print the ratio of the whole step). Compiling it takes ~5 s, so the shared
library is cached on disk under a key made of the Function's serialization, the flags, the
compiler, the CasADi version and the machine architecture: the first episode on a machine
compiles, later ones (and other processes of a sweep) load the cached file.

The generated code does the same IEEE operations in the same order as the virtual machine (no
``-ffast-math``, no FMA contraction at the default ``x86-64`` target), so the results agree
bit for bit (tested). Without a C compiler, or when compiling fails, :func:`compile_function`
logs a warning and returns the Function unchanged.

A whole HQP step (:func:`compile_step`: the MX graph of every level, its DAQP solves and the
call of the compiled problem function) is compiled the same way, at ``-O2``, against the DAQP
library that ships inside the casadi wheel (``libdaqpstat.a`` and its headers): CasADi generates
the same DAQP calls its plugin makes, so the step gives the same output bit for bit, ~15-20 %
faster (dual-arm harvest states; most of the rest is DAQP's own work). It links against the
problem function's library, which must have been compiled here first. A graph that CasADi cannot
generate C for (a Python callback, another QP plugin) stays interpreted.

Cache directory: ``$HARVEST_SIM_CACHE`` if set, else ``~/.cache/harvest-sim``; the compiler:
``$CC`` if set, else ``cc``. ``HARVEST_SIM_NATIVE_STEP=0`` keeps every HQP step interpreted
(the problem function is still compiled).
"""

from __future__ import annotations

import hashlib
import logging
import os
import platform
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import casadi as ca

log = logging.getLogger(__name__)

#: Optimization flags (project's choice: -O2 is ~15 % faster per call but compiles ~60 % longer).
COMPILE_FLAGS = ("-O1",)
#: Flags of a whole HQP step (project's choice: its ~8,000 lines of C compile in ~2.5 s at -O2,
#: which is ~10 % faster per step than -O1; -O3 is no faster). No -ffast-math, no -march: the
#: IEEE operations stay those of the virtual machine, in the same order.
STEP_COMPILE_FLAGS = ("-O2",)
#: Environment variable naming the cache directory.
CACHE_ENV = "HARVEST_SIM_CACHE"
#: Environment variable that switches the compiled HQP step off (``0``).
NATIVE_STEP_ENV = "HARVEST_SIM_NATIVE_STEP"

#: the shared library of every Function compiled (or loaded) in this process, by name: a graph
#: that calls one links against it
_LIBRARIES: dict[str, Path] = {}
#: Longest compile allowed [s] before falling back to the interpreted Function.
COMPILE_TIMEOUT_S = 300.0


def cache_dir() -> Path:
    """Directory of the compiled libraries (``$HARVEST_SIM_CACHE`` or ``~/.cache/harvest-sim``)."""
    root = os.environ.get(CACHE_ENV)
    base = Path(root).expanduser() if root else Path.home() / ".cache" / "harvest-sim"
    return base / f"casadi-{ca.__version__}"


def compile_function(fun: ca.Function, directory: Path | None = None, *,
                     flags: tuple[str, ...] | None = None, link: tuple[ca.Function, ...] = (),
                     daqp: bool = False) -> ca.Function:
    """``fun`` as a native shared library (compiled now, or loaded from the cache).

    The returned Function has the same inputs and outputs and can be called numerically or
    inside an MX graph. Its name is ``fun``'s with the cache key appended (each library exports
    a symbol of its own). On any failure the original ``fun`` is returned and a warning logged.

    Args:
        flags: compiler flags (default :data:`COMPILE_FLAGS`).
        link: Functions compiled earlier by this module that ``fun`` calls (their libraries are
            linked in).
        daqp: ``fun`` calls the DAQP conic plugin: compile against the DAQP of the casadi wheel.
    """
    flags = COMPILE_FLAGS if flags is None else tuple(flags)
    compiler = shutil.which(os.environ.get("CC", "cc"))
    if compiler is None:
        log.warning("no C compiler (cc or $CC) found: %s stays interpreted", fun.name())
        return fun
    libraries = []
    for dep in link:
        library = _LIBRARIES.get(dep.name())
        if library is None:
            log.warning("%s calls %s, which is not compiled: it stays interpreted", fun.name(),
                        dep.name())
            return fun
        libraries.append(library)
    extra: list[str] = []
    if daqp:
        root = Path(ca.__file__).parent
        static = root / "libdaqpstat.a"
        if not (static.is_file() and (root / "include" / "daqp" / "api.h").is_file()):
            log.warning("the casadi wheel has no DAQP library and headers (%s): %s stays "
                        "interpreted", static, fun.name())
            return fun
        extra = [f"-I{root / 'include'}", str(static)]
    try:
        key = hashlib.sha256()
        key.update(fun.serialize().encode())
        key.update(repr((flags, compiler, ca.__version__, platform.machine())).encode())
        if libraries or extra:  # (a plain Function keeps the key of earlier versions)
            key.update(repr(([lib.name for lib in libraries], extra)).encode())
    except RuntimeError as exc:  # e.g. a Python callback inside the graph
        log.warning("%s cannot be compiled (%s); it stays interpreted", fun.name(),
                    str(exc).splitlines()[0] if str(exc) else exc)
        return fun
    name = f"{fun.name()}_{key.hexdigest()[:20]}"
    # absolute: a library that links against this one records its path
    directory = (cache_dir() if directory is None else Path(directory)).absolute()
    library = directory / f"{name}.so"
    try:
        if not library.exists():
            _build(fun, name, compiler, directory, library, flags,
                   [*extra, *map(str, libraries)])
        compiled = ca.external(name, str(library))
        _LIBRARIES[name] = library
        return compiled
    except subprocess.CalledProcessError as exc:
        detail = exc.stderr.decode(errors="replace").strip().splitlines()[:1]
        log.warning("compiling %s failed (%s%s); it stays interpreted", fun.name(), exc,
                    f": {detail[0]}" if detail else "")
    except (OSError, RuntimeError, subprocess.SubprocessError) as exc:
        log.warning("compiling %s failed (%s); it stays interpreted", fun.name(), exc)
    return fun


def native_step_enabled() -> bool:
    """False when ``$HARVEST_SIM_NATIVE_STEP`` is ``0`` (every HQP step stays interpreted)."""
    return os.environ.get(NATIVE_STEP_ENV, "1").strip() not in ("0", "false", "no", "off")


def _build(fun: ca.Function, name: str, compiler: str, directory: Path, library: Path,
           flags: tuple[str, ...], extra: list[str]) -> None:
    """Generate C for a wrapper named ``name`` around ``fun`` and compile it to ``library``.

    The wrapper makes the exported symbol unique; ``fun``'s body is generated as a static
    function inside it. Written to a temporary file first and renamed, so processes compiling
    the same Function at once never load a half-written library. ``extra``: include flags,
    static libraries and the shared libraries of compiled Functions ``fun`` calls (linked by
    absolute path, so the loader finds them in the cache)."""
    directory.mkdir(parents=True, exist_ok=True)
    args = [ca.MX.sym(fun.name_in(i), fun.sparsity_in(i)) for i in range(fun.n_in())]
    wrapper = ca.Function(name, args, fun.call(args), fun.name_in(), fun.name_out())
    log.info("compiling %s to native code (once per machine, a few seconds; cached in %s)",
             fun.name(), directory)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(dir=directory) as tmp:
        generator = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        generator.add(wrapper)
        source = generator.generate(tmp + os.sep)
        partial = Path(tmp) / f"{name}.so"
        subprocess.run([compiler, *flags, "-shared", "-fPIC", "-o", str(partial), source,
                        *extra, "-lm"], check=True, capture_output=True,
                       timeout=COMPILE_TIMEOUT_S)
        os.replace(partial, library)
    log.info("compiled %s in %.1f s", fun.name(), time.perf_counter() - t0)
