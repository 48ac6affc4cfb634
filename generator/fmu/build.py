"""Stage 9: compile the generated C, package the FMU, validate it, write it atomically.

The binary is compiled directly with the system C compiler (`$CC`, else `cc`) with warnings as
errors; the FMI headers come from the installed fmpy package at build time (never copied into
the repository). The FMU carries its `sources/` so that `fmpy compile` (CMake) rebuilds it.
An FMU is validated with fmpy's validation before it is moved to its final path with
os.replace, so a failed build never leaves a partial file.

    >>> build_plant_fmu(builtin_model(), Path("fmus/duffing_plant.fmu"))   # doctest: +SKIP
"""

from __future__ import annotations

import hashlib
import os
import re
import shlex
import shutil
import subprocess
import tempfile
import zipfile
from pathlib import Path

from ..errors import BuildError
from ..model.plant import Plant
from ..synthesis.realization import RealizedController
from .codegen import FmuSources, generate_controller_sources, generate_gain_sources, generate_plant_sources

# -fvisibility=hidden: only the FMI functions (FMI2_Export / FMI3_Export) are exported, so the
# internal symbols (model_*, fmu_*, zoh_*) of two FMUs in one process never bind to each other
C_FLAGS = ("-std=c99", "-O2", "-fPIC", "-fvisibility=hidden", "-Wall", "-Wextra", "-Werror", "-shared")
_ZIP_DATE = (2024, 1, 1, 0, 0, 0)        # fixed timestamps: identical inputs give identical FMUs


def fmi_headers_dir() -> Path:
    """fmpy's c-code folder (fmi2Functions.h, fmi3Functions.h, ...)."""
    import fmpy
    path = Path(fmpy.__file__).resolve().parent / "c-code"
    if not (path / "fmi2Functions.h").is_file():
        raise BuildError(f"the FMI headers are missing from the installed fmpy ({path})")
    return path


def c_compiler() -> list[str]:
    """The C compiler command: $CC if set, else `cc`; BuildError if it is not on PATH."""
    command = shlex.split(os.environ.get("CC", "").strip() or "cc")
    if shutil.which(command[0]) is None:
        raise BuildError(f"no C compiler: '{command[0]}' is not on PATH (install cc/gcc or set CC)")
    return command


def binary_folder(fmi_version: int) -> str:
    import fmpy
    return fmpy.platform if fmi_version == 2 else fmpy.platform_tuple


CACHE_ENV = "LPVFMU_CACHE_DIR"
_LINK_ERROR = re.compile(r"undefined reference|collect2|\bld: ")


def object_cache_dir() -> Path | None:
    """Where compiled component-independent objects (the FMI wrappers) are kept:
    $LPVFMU_CACHE_DIR (empty: no cache), else $XDG_CACHE_HOME/lpvfmu/objects, else
    ~/.cache/lpvfmu/objects."""
    override = os.environ.get(CACHE_ENV)
    if override is not None:
        return Path(override) if override.strip() else None
    base = os.environ.get("XDG_CACHE_HOME", "").strip()
    return (Path(base) if base else Path.home() / ".cache") / "lpvfmu" / "objects"


def _compiler_identity(cc: list[str]) -> str:
    """The compiler command and the file it runs (path, size, mtime): a new compiler, or a
    new version of it, gets new cache entries without running it."""
    exe = shutil.which(cc[0])
    try:
        st = os.stat(os.path.realpath(exe))
        stamp = f"{os.path.realpath(exe)}:{st.st_size}:{st.st_mtime_ns}"
    except (OSError, TypeError):
        stamp = "?"
    return "\0".join(cc + [stamp])


_QUOTE_INCLUDE = re.compile(r'^\s*#\s*include\s*"([^"]+)"', re.MULTILINE)


def _included_files(path: Path, search: list[Path]) -> list[Path]:
    """`path` and every file it includes with #include "..." (recursively), found in the
    folder of the including file or in `search`; system headers (<...>) are not followed."""
    found, todo = [], [path]
    while todo:
        current = todo.pop()
        if current in found:
            continue
        found.append(current)
        for name in _QUOTE_INCLUDE.findall(current.read_text(encoding="utf-8", errors="replace")):
            for folder in [current.parent] + search:
                if (folder / name).is_file():
                    todo.append(folder / name)
                    break
    return found


def _shared_object_key(cc: list[str], flags, sources_dir: Path, name: str) -> str:
    """Hash of what the object of `name` depends on: the compiler, the flags, the source and
    the headers it includes (the FMI headers among them)."""
    digest = hashlib.sha256()
    for part in (_compiler_identity(cc), " ".join(flags), name):
        digest.update(part.encode() + b"\0")
    for path in _included_files(sources_dir / name, [sources_dir, fmi_headers_dir()]):
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()[:40]


def _run_compiler(jobs) -> list[tuple[str, int, str]]:
    """Run the (name, command) jobs in parallel: [(name, returncode, output)]."""
    running = [(name, subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))
               for name, cmd in jobs]
    results = []
    try:
        for name, proc in running:
            out, _ = proc.communicate(timeout=300)
            results.append((name, proc.returncode, out))
    finally:
        for _, proc in running:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    return results


def _shared_object(cc, compile_flags, include, sources_dir: Path, name: str,
                   scratch: Path) -> tuple[Path, list | None]:
    """The object of the component-independent source `name`: (path, None) when the cache
    holds it, else (path to write, the command that compiles it). Cache entries are written to
    a temporary file and os.replace'd, so concurrent builds never see a partial object."""
    cache = object_cache_dir()
    if cache is not None:
        key = _shared_object_key(cc, compile_flags, sources_dir, name)
        cached = cache / f"{Path(name).stem}-{key}.o"
        if cached.is_file():
            return cached, None
        try:
            cache.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{cached.name}.", suffix=".tmp", dir=cache)
            os.close(fd)
        except OSError:
            cache = None                 # not writable: compile into the build folder
        else:
            return cached, cc + compile_flags + include + ["-c", str(sources_dir / name), "-o", tmp]
    obj = scratch / (Path(name).stem + ".o")
    return obj, cc + compile_flags + include + ["-c", str(sources_dir / name), "-o", str(obj)]


def compile_binary(sources_dir: Path, source_files, target: Path, shared_sources=()) -> None:
    """Compile the listed sources into the shared library `target`.

    Sources listed in `shared_sources` do not depend on the component (the FMI wrapper, a
    controller's zoh.c): their object comes from the user cache (object_cache_dir) when it holds
    one for this compiler, these flags and these exact sources and included headers. The
    component's own sources are then compiled and linked in one compiler call; on a cache miss
    the missing objects are compiled at the same time, into the cache. A cached object that
    does not link is dropped from the cache and compiled again."""
    cc = c_compiler()
    try:
        cached = _compile_binary(cc, sources_dir, source_files, target, shared_sources)
        if cached:      # a cached object did not link (e.g. damaged): compile everything afresh
            for obj in cached:
                obj.unlink(missing_ok=True)
            _compile_binary(cc, sources_dir, source_files, target, shared_sources, retry=False)
    except OSError as exc:
        raise BuildError(f"cannot run the C compiler '{cc[0]}': {exc}") from None
    except subprocess.TimeoutExpired:
        raise BuildError(f"compiling {target.stem} timed out") from None


def _compile_binary(cc, sources_dir: Path, source_files, target: Path, shared_sources,
                    retry=True) -> list[Path]:
    """One attempt of compile_binary; returns the cached objects to drop when linking them
    failed and `retry` is set (else raises BuildError)."""
    include = ["-I", str(sources_dir), "-I", str(fmi_headers_dir())]
    compile_flags = [f for f in C_FLAGS if f != "-shared"]
    own = [name for name in source_files if name not in shared_sources]
    objects, jobs, pending = [], [], []          # pending: (cache path, temporary file written)
    for name in (name for name in source_files if name in shared_sources):
        obj, command = _shared_object(cc, compile_flags, include, sources_dir, name, target.parent)
        objects.append(obj)
        if command is not None:
            jobs.append((name, command))
            pending.append((obj, Path(command[-1])))
    try:
        if jobs:        # cache miss: every translation unit in parallel, then one link step
            own_objects = [target.parent / (Path(name).stem + ".o") for name in own]
            results = _run_compiler(jobs + [
                (name, cc + compile_flags + include + ["-c", str(sources_dir / name), "-o", str(obj)])
                for name, obj in zip(own, own_objects)])
            for (_, code, _), (final, written) in zip(results, pending):
                if code == 0 and written != final:
                    os.replace(written, final)      # atomic: concurrent builds see whole objects
            for name, code, out in results:
                if code != 0:
                    raise BuildError(f"compiling {name} of {target.stem} failed: {_first_error(out)}")
            link = cc + list(C_FLAGS) + [str(o) for o in own_objects + objects] + ["-o", str(target), "-lm"]
            (_, code, out), = _run_compiler([("link", link)])
            if code != 0:
                raise BuildError(f"linking {target.name} failed: {_first_error(out)}")
            for obj in own_objects:
                obj.unlink()
            return []
        # the common case: one compiler call for the component's sources
        command = (cc + list(C_FLAGS) + include + [str(sources_dir / name) for name in own]
                   + [str(o) for o in objects] + ["-o", str(target), "-lm"])
        (_, code, out), = _run_compiler([("build", command)])
        if code != 0 and _LINK_ERROR.search(out):
            if retry and objects:
                return objects
            raise BuildError(f"linking {target.name} failed: {_first_error(out)}")
        if code != 0:
            raise BuildError(f"compiling {', '.join(own)} of {target.stem} failed: {_first_error(out)}")
        return []
    finally:
        for final, written in pending:
            if written != final and written.exists():
                written.unlink()


def _first_error(text: str) -> str:
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    return next((ln for ln in lines if "error" in ln.lower()), lines[0] if lines else "no compiler output")


def build_fmu(sources: FmuSources, out_path: Path) -> Path:
    """Compile, zip and validate `sources` into the FMU `out_path` (written atomically)."""
    import fmpy
    from fmpy.validation import validate_fmu

    out_path = Path(out_path)
    out_dir = out_path.parent if str(out_path.parent) else Path(".")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BuildError(f"cannot create the output folder {out_dir}: {exc}") from None
    if not os.access(out_dir, os.W_OK):
        raise BuildError(f"cannot write to the output folder {out_dir}")

    with tempfile.TemporaryDirectory(prefix="lpvfmu-build-") as tmp:
        root = Path(tmp)
        for rel, text in sources.files.items():
            path = root / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text, encoding="utf-8")
        binary = (root / "binaries" / binary_folder(sources.fmi_version) /
                  (sources.model_identifier + fmpy.sharedLibraryExtension))
        binary.parent.mkdir(parents=True)
        compile_binary(root / "sources", sources.source_files, binary, sources.shared_sources)

        fd, tmp_name = tempfile.mkstemp(prefix=f".{out_path.name}.", suffix=".tmp", dir=out_dir)
        os.close(fd)
        tmp_fmu = Path(tmp_name)
        try:
            _zip_folder(root, tmp_fmu)
            problems = validate_fmu(str(tmp_fmu))
            if problems:
                raise BuildError(f"{out_path.name} fails fmpy's validation: {problems[0].strip().splitlines()[0]}"
                                 + (f" (+{len(problems) - 1} more)" if len(problems) > 1 else ""))
            os.replace(tmp_fmu, out_path)
        finally:
            if tmp_fmu.exists():
                tmp_fmu.unlink()
    return out_path


def _zip_folder(root: Path, target: Path) -> None:
    with zipfile.ZipFile(target, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for path in sorted(p for p in root.rglob("*") if p.is_file()):
            info = zipfile.ZipInfo(path.relative_to(root).as_posix(), date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, path.read_bytes())


def build_plant_fmu(plant: Plant, out_path: Path, *, fmi_version: int = 2,
                    model_source: str | None = None) -> Path:
    """The plant FMU: inputs u and d_in, outputs y and the states, parameters from the model."""
    return build_fmu(generate_plant_sources(plant, fmi_version, model_source), out_path)


def build_controller_fmu(controller: RealizedController, plant: Plant, out_path: Path, *,
                         fmi_version: int = 2, model_source: str | None = None) -> Path:
    """The controller FMU: inputs r and y, outputs u, rho and rho_clipped."""
    return build_fmu(generate_controller_sources(controller, plant, fmi_version, model_source), out_path)


def build_gain_fmu(out_path: Path, *, fmi_version: int = 2) -> Path:
    """A trivial FMU (y = k u) built the same way: the baseline of the doStep benchmark."""
    return build_fmu(generate_gain_sources(fmi_version), out_path)
