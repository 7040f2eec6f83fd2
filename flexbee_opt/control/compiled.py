"""Compile CasADi functions to C once (code generation + gcc -O2) and cache the shared library.

CasADi's ``jit`` option recompiles at every construction (minutes at -O3 for an NMPC); here the
generated C source itself is hashed (with the compiler command and the CasADi version), so an
unchanged problem loads its library from the cache in milliseconds and any change to the problem
gives a new file. :func:`cached_functions` goes one step further for the NMPC: its library is named
by a key that determines the source (the problem's parameters and settings, the CasADi version and
a digest of this package's own code, :func:`package_digest`), so a hit skips building the
derivatives and generating the C (0.5 s a controller, which a campaign pays per flight).
Cache directory: ``$FLEXBEE_OPT_CACHE`` or ``~/.cache/flexbee-opt``.

Loading a shared library runs its code, so the cache is trusted only as far as it is checked: the
folder must be the user's own and not writable by group or others (created 0700; else
:class:`UnsafeCache` names it), and a library is loaded only if the SHA-256 recorded beside it
(``NAME.so.sha256``) when it was built matches; a truncated, replaced or foreign file is rebuilt.
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import stat
import subprocess
import tempfile
import time
from collections.abc import Callable, Sequence
from functools import lru_cache
from pathlib import Path

import casadi as ca

log = logging.getLogger(__name__)

COMPILER = "gcc"
COMPILER_FLAGS = ("-O2", "-shared", "-fPIC")


class UnsafeCache(RuntimeError):
    """A cache folder someone else owns or may write: its libraries cannot be trusted."""


def check_cache_dir(cache: Path) -> Path:
    """Create ``cache`` (0700) if missing; refuse it unless the user owns it and only the user may write it."""
    cache.mkdir(mode=0o700, parents=True, exist_ok=True)
    info = cache.stat()
    if info.st_uid != os.getuid():
        raise UnsafeCache(f"compile cache {cache} belongs to uid {info.st_uid}, not to this user ({os.getuid()})")
    if info.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise UnsafeCache(f"compile cache {cache} is writable by group or others (mode {stat.filemode(info.st_mode)}); "
                          f"chmod go-w it or choose another FLEXBEE_OPT_CACHE")
    return cache


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _trusted(library: Path) -> bool:
    """The library exists, is the user's, and matches the checksum recorded when it was built."""
    record = library.with_name(library.name + ".sha256")
    try:
        if library.stat().st_uid != os.getuid() or library.stat().st_mode & (stat.S_IWGRP | stat.S_IWOTH):
            return False
        return record.read_text().strip() == _sha256(library)
    except OSError:
        return False


def default_cache_dir() -> Path:
    """``$FLEXBEE_OPT_CACHE``, or ``~/.cache/flexbee-opt`` when it is unset or empty (not the working folder)."""
    return Path(os.environ.get("FLEXBEE_OPT_CACHE") or Path.home() / ".cache" / "flexbee-opt")


def compiler_available() -> bool:
    """True when the C compiler the cache builds with is on PATH."""
    return shutil.which(COMPILER) is not None


def _require_compiler() -> None:
    if shutil.which(COMPILER) is None:
        raise RuntimeError(f"compiling the NMPC needs the C compiler {COMPILER!r} on PATH")


def _library_path(stem: str, digest_text: str, cache_dir: Path | None, extra_flags: Sequence[str] = ()) -> Path:
    cache = check_cache_dir(Path(cache_dir) if cache_dir is not None else default_cache_dir())
    digest = hashlib.sha256("\n".join([digest_text, COMPILER, *COMPILER_FLAGS, *extra_flags,
                                       ca.__version__]).encode()).hexdigest()
    return cache / f"{stem}_{digest[:20]}.so"


def _build_library(source: str, stem: str, library: Path, extra_flags: Sequence[str] = ()) -> Path:
    """Compile C ``source`` into ``library`` (atomically, with its checksum record); callers check the compiler.
    ``extra_flags``: include and link flags (``-I``, ``-L``, ``-l``, ``-Wl,...``), placed around the source."""
    if library.exists():
        log.warning("rebuilding %s: its checksum does not match the one recorded at build", library)
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(dir=library.parent) as build:
        c_file = Path(build) / f"{stem}.c"
        c_file.write_text(source)
        partial = Path(build) / library.name
        includes = [flag for flag in extra_flags if flag.startswith("-I")]
        links = [flag for flag in extra_flags if not flag.startswith("-I")]
        command = [COMPILER, *COMPILER_FLAGS, *includes, str(c_file), "-o", str(partial), *links, "-lm"]
        built = subprocess.run(command, capture_output=True, text=True)
        if built.returncode != 0:
            raise RuntimeError(f"compiling {stem} failed ({' '.join(command)}):\n{built.stderr[-3000:]}")
        checksum = Path(build) / f"{library.name}.sha256"
        checksum.write_text(_sha256(partial) + "\n")
        os.replace(partial, library)  # atomic: a concurrent run never loads a half-written library
        os.replace(checksum, library.with_name(library.name + ".sha256"))
    log.info("compiled %s in %.1f s -> %s", stem, time.perf_counter() - started, library)
    return library


def _compile_source(source: str, stem: str, cache_dir: Path | None) -> Path:
    """The shared library of C ``source``, from the cache when this exact source was built before."""
    _require_compiler()
    library = _library_path(stem, source, cache_dir)
    return library if _trusted(library) else _build_library(source, stem, library)


def _generate(functions: Sequence[ca.Function], stem: str) -> str:
    generator = ca.CodeGenerator(f"{stem}.c", {"with_header": False})
    for function in functions:
        generator.add(function)
    return generator.dump()


def compile_library(functions: Sequence[ca.Function], stem: str, cache_dir: Path | None = None) -> Path:
    """The path of one compiled (and cached, checksum-verified) shared library holding ``functions``."""
    return _compile_source(_generate(functions, stem), stem, cache_dir)


def compile_functions(functions: list[ca.Function], stem: str, cache_dir: Path | None = None) -> list[ca.Function]:
    """The same functions, loaded from one compiled (and cached) shared library."""
    library = compile_library(functions, stem, cache_dir)
    return [ca.external(function.name(), str(library)) for function in functions]


@lru_cache(maxsize=1)
def package_digest() -> str:
    """SHA-256 of the Python sources that build the compiled expressions: the package's top-level modules (the
    model, its wrench, parameters, RK4, rotations, kinematics) and ``control/`` (the OCP and its solvers). Any change
    there gives a new key; a change elsewhere (a benchmark, the CLI, campaigns) keeps the cached libraries."""
    root = Path(__file__).resolve().parents[1]
    digest = hashlib.sha256()
    for path in sorted([*root.glob("*.py"), *(root / "control").glob("*.py")]):
        digest.update(path.relative_to(root).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def cached_library(stem: str, key: str, names: Sequence[str], build: Callable[[], list[ca.Function]],
                   cache_dir: Path | None = None, extra_source: str = "", extra_flags: Sequence[str] = ()) -> Path:
    """The library cached under ``key`` holding functions ``names``; on a miss ``build()`` makes them (in that
    order) and they are compiled under that name, with ``extra_source`` (C that may call them) after their
    generated code and ``extra_flags`` on the compiler's command line. ``key`` must determine the functions: it
    is combined with :func:`package_digest`, the compiler command and the CasADi version."""
    _require_compiler()
    library = _library_path(stem, f"key:{key}:{package_digest()}", cache_dir, extra_flags)
    if not _trusted(library):
        functions = build()
        found = [function.name() for function in functions]
        if found != list(names):
            raise ValueError(f"cached_functions({stem!r}): build() gave {found}, expected {list(names)}")
        _build_library(_generate(functions, stem) + extra_source, stem, library, extra_flags)
    return library


def cached_functions(stem: str, key: str, names: Sequence[str], build: Callable[[], list[ca.Function]],
                     cache_dir: Path | None = None) -> list[ca.Function]:
    """Functions ``names`` from the library :func:`cached_library` keeps under ``key``."""
    library = cached_library(stem, key, names, build, cache_dir)
    return [ca.external(name, str(library)) for name in names]


def compiled_nlpsol(name: str, plugin: str, nlp: dict, options: dict, compiled_options: dict,
                    cache_dir: Path | None = None) -> ca.Function:
    """An ``nlpsol`` whose NLP functions (objective, constraints and derivatives) run compiled C.

    The solver is first built symbolically so CasADi derives every function it needs, those are
    generated and compiled, then the solver is rebuilt on the shared library with
    ``compiled_options`` (plugins that detect structure from expressions need it stated there).
    """
    symbolic = ca.nlpsol(name, plugin, nlp, options)
    with tempfile.TemporaryDirectory() as scratch:
        source_file = Path(scratch) / f"{name}.c"
        cwd = os.getcwd()
        os.chdir(scratch)  # generate_dependencies writes into the working directory
        try:
            symbolic.generate_dependencies(source_file.name)
        finally:
            os.chdir(cwd)
        source = source_file.read_text()
    library = _compile_source(source, name, cache_dir)
    return ca.nlpsol(name, plugin, str(library), {**options, **compiled_options})
