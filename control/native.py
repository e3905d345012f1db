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

Cache directory: ``$HARVEST_SIM_CACHE`` if set, else ``~/.cache/harvest-sim``; the compiler:
``$CC`` if set, else ``cc``.
"""

from __future__ import annotations

import hashlib
import logging
import os
import platform
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

log = logging.getLogger(__name__)

#: Optimization flags (project's choice: -O2 is ~15 % faster per call but compiles ~60 % longer).
COMPILE_FLAGS = ("-O1",)
#: Environment variable naming the cache directory.
CACHE_ENV = "HARVEST_SIM_CACHE"
#: Longest compile allowed [s] before falling back to the interpreted Function.
COMPILE_TIMEOUT_S = 300.0


def cache_dir() -> Path:
    """Directory of the compiled libraries (``$HARVEST_SIM_CACHE`` or ``~/.cache/harvest-sim``)."""
    root = os.environ.get(CACHE_ENV)
    base = Path(root).expanduser() if root else Path.home() / ".cache" / "harvest-sim"
    return base / f"casadi-{ca.__version__}"


def compile_function(fun: ca.Function, directory: Path | None = None) -> ca.Function:
    """``fun`` as a native shared library (compiled now, or loaded from the cache).

    The returned Function has the same inputs and outputs and can be called numerically or
    inside an MX graph. Its name is ``fun``'s with the cache key appended (each library exports
    a symbol of its own). On any failure the original ``fun`` is returned and a warning logged.
    """
    compiler = shutil.which(os.environ.get("CC", "cc"))
    if compiler is None:
        log.warning("no C compiler (cc or $CC) found: %s stays interpreted", fun.name())
        return fun
    key = hashlib.sha256()
    key.update(fun.serialize().encode())
    key.update(repr((COMPILE_FLAGS, compiler, ca.__version__, platform.machine())).encode())
    name = f"{fun.name()}_{key.hexdigest()[:20]}"
    directory = cache_dir() if directory is None else Path(directory)
    library = directory / f"{name}.so"
    try:
        if not library.exists():
            _build(fun, name, compiler, directory, library)
        return ca.external(name, str(library))
    except subprocess.CalledProcessError as exc:
        detail = exc.stderr.decode(errors="replace").strip().splitlines()[:1]
        log.warning("compiling %s failed (%s%s); it stays interpreted", fun.name(), exc,
                    f": {detail[0]}" if detail else "")
    except (OSError, RuntimeError, subprocess.SubprocessError) as exc:
        log.warning("compiling %s failed (%s); it stays interpreted", fun.name(), exc)
    return fun


def _build(fun: ca.Function, name: str, compiler: str, directory: Path, library: Path) -> None:
    """Generate C for a wrapper named ``name`` around ``fun`` and compile it to ``library``.

    The wrapper makes the exported symbol unique; ``fun``'s body is generated as a static
    function inside it. Written to a temporary file first and renamed, so processes compiling
    the same Function at once never load a half-written library."""
    directory.mkdir(parents=True, exist_ok=True)
    args = [ca.MX.sym(fun.name_in(i), fun.sparsity_in(i)) for i in range(fun.n_in())]
    wrapper = ca.Function(name, args, fun.call(args), fun.name_in(), fun.name_out())
    log.info("compiling %s to native code (once per machine, a few seconds; cached in %s)",
             fun.name(), directory)
    with tempfile.TemporaryDirectory(dir=directory) as tmp:
        generator = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        generator.add(wrapper)
        source = generator.generate(tmp + os.sep)
        partial = Path(tmp) / f"{name}.so"
        subprocess.run([compiler, *COMPILE_FLAGS, "-shared", "-fPIC", "-o", str(partial),
                        source, "-lm"], check=True, capture_output=True,
                       timeout=COMPILE_TIMEOUT_S)
        os.replace(partial, library)
