"""Remove what an installed venv carries only for building against it, in the image's build
stage (the runtime stage copies the result).

    python3 deploy/slim_venv.py /opt/venv

Removed: C/C++ headers, static libraries, CMake and pkg-config files (pinocchio's boost
headers alone are ~170 MB); the packages' own test suites; SCS's MKL build, which SCS
loads only when asked for MKL; CasADi's solver plugins other than the ones the planner
calls, and the libraries only they need; two optional packages the service never uses;
pip and setuptools. Byte-identical files (CasADi and assimp ship each shared library three
times, as lib.so, lib.so.N and lib.so.N.M) become relative symlinks to one copy. Prints
what it saved; the image's build then imports every package and plans once, so a removal
that breaks something fails the build.
"""

from __future__ import annotations

import hashlib
import os
import pathlib
import shutil
import subprocess
import sys

DIRS = ("include", "cmake", "pkgconfig", "tests", "test")
"""Folder names removed wherever they sit under site-packages (``test``/``tests`` only
where they hold test files, not a package's runtime module of that name)."""
FILE_SUFFIXES = (".a", ".la", ".h", ".hpp", ".hxx", ".pyi.in")
"""File kinds removed wherever they sit."""
FILE_GLOBS = ("scs/_scs_mkl*.so",)
"""Optional builds loaded only on request."""
UNINSTALL = ("embreex", "sparsediffpy", "setuptools", "wheel", "pip")
"""embreex: trimesh's optional ray-casting accelerator (trimesh falls back to its own);
sparsediffpy: cvxpy's differentiation engine for nonlinear programs (the planner's cvxpy
programs are conic); the installers, not needed to run (pip last: it uninstalls the rest)."""
CASADI_PLUGINS = ("nlpsol_ipopt",)
"""The CasADi plugins the planner loads (``ca.nlpsol(..., "ipopt", ...)`` in the time
allocation). CasADi opens plugins by name at run time, so the others can go."""
MIN_DEDUPE_BYTES = 64 * 1024


def _size(path: pathlib.Path) -> int:
    return sum(p.lstat().st_size for p in path.rglob("*") if not p.is_symlink() and p.is_file())


def _is_test_dir(d: pathlib.Path) -> bool:
    return any(p.name.startswith("test_") or p.name.endswith("_test.py") or p.name == "conftest.py"
               for p in d.rglob("*.py"))


def _is_elf(f: pathlib.Path) -> bool:
    with f.open("rb") as fh:
        return fh.read(4) == b"\x7fELF"


def _casadi_plugins_only(casadi: pathlib.Path) -> None:
    """Keep CasADi's module, its core library, the plugins in CASADI_PLUGINS and what they
    link (``ldd``, which resolves the $ORIGIN run paths); drop every other binary in it."""
    roots = [p for p in casadi.iterdir() if p.name.startswith("_casadi") and p.suffix == ".so"]
    roots += [casadi / f"libcasadi_{name}.so" for name in CASADI_PLUGINS]
    missing = [r for r in roots if not r.exists()]
    if missing:
        raise SystemExit(f"slim_venv: CasADi has no {missing}: update CASADI_PLUGINS")
    keep: set[pathlib.Path] = set()
    for root in roots:
        keep |= {root, root.resolve()}
        out = subprocess.run(["ldd", str(root)], capture_output=True, text=True, check=True).stdout
        for line in out.splitlines():
            if "=>" in line and "not found" in line:
                raise SystemExit(f"slim_venv: {root.name} lacks a library: {line.strip()}")
            parts = line.split("=>")
            if len(parts) == 2 and parts[1].split():
                lib = pathlib.Path(parts[1].split()[0])
                if lib.is_relative_to(casadi):
                    keep |= {lib, lib.resolve()}
    for f in list(casadi.iterdir()):
        if f in keep or not f.is_file():
            continue
        if f.is_symlink() or _is_elf(f):
            f.unlink()


def slim(venv: pathlib.Path, *, uninstall: tuple[str, ...] = UNINSTALL) -> None:
    (site,) = venv.glob("lib/python3*/site-packages")
    before = _size(venv)
    for name in uninstall:
        subprocess.run([str(venv / "bin" / "python"), "-m", "pip", "uninstall", "-q", "-y", name],
                       check=False, capture_output=True)
    for d in sorted(site.rglob("*"), key=lambda p: len(p.parts)):
        if d.is_dir() and not d.is_symlink() and d.name in DIRS and d.exists():
            if d.name in ("tests", "test") and not _is_test_dir(d):
                continue
            shutil.rmtree(d)
    for f in list(site.rglob("*")):
        if f.is_file() and not f.is_symlink() and f.name.endswith(FILE_SUFFIXES):
            f.unlink()
    for pattern in FILE_GLOBS:
        for f in site.glob(pattern):
            f.unlink()
    if (site / "casadi").is_dir():
        _casadi_plugins_only(site / "casadi")
    # One copy of each byte-identical file, the others relative symlinks to it.
    first: dict[tuple[int, str], pathlib.Path] = {}
    for f in sorted(site.rglob("*")):
        if f.is_symlink() or not f.is_file() or f.stat().st_size < MIN_DEDUPE_BYTES:
            continue
        key = (f.stat().st_size, hashlib.sha256(f.read_bytes()).hexdigest())
        if key in first:
            target = os.path.relpath(first[key], f.parent)
            f.unlink()
            f.symlink_to(target)
        else:
            first[key] = f
    after = _size(venv)
    print(f"slim_venv: {before / 1e6:.0f} MB -> {after / 1e6:.0f} MB")


if __name__ == "__main__":
    slim(pathlib.Path(sys.argv[1] if len(sys.argv) > 1 else "/opt/venv"))
