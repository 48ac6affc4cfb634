"""Stage 9: compile the generated C, package the FMU, validate it, write it atomically.

The binaries are compiled with warnings as errors for every platform the FMU carries
(generator.platforms: the host's own with the system C compiler, `$CC` else `cc`; the others
with zig cc); the FMI headers come from the installed fmpy package at build time (never copied
into the repository). Every binary is stripped and checked (architecture, FMI-only exports,
glibc <= 2.17 on Linux) before it is packed. The FMU carries its `sources/` so that
`fmpy compile` (CMake) rebuilds it. An FMU is validated with fmpy's validation before it is
moved to its final path with os.replace, so a failed build never leaves a partial file; the
same inputs (and compilers) give the same bytes.

    >>> build_plant_fmu(builtin_model(), Path("fmus/duffing_plant.fmu"))   # doctest: +SKIP
    >>> build_plant_fmu(builtin_model(), Path("all.fmu"), platforms="all")  # doctest: +SKIP
"""

from __future__ import annotations

import concurrent.futures
import hashlib
import os
import re
import shutil
import stat
import subprocess
import tempfile
import zipfile
from pathlib import Path

from ..errors import BuildError
from ..model.plant import Plant
from ..synthesis.realization import RealizedController
from .codegen import DEFAULT_FMI_VERSION, FmuSources
from .controller_sources import generate_controller_sources, generate_gain_sources
from .plant_sources import generate_plant_sources
from .platforms import (
    Target,
    Toolchain,
    check_binary,
    describe_binaries,
    folder_targets,
    host_target,
    native_folder,
    resolve_platforms,
    system_compiler,
    toolchain,
)
from .shared_library import normalize_macho_image, universal_macho

# -fvisibility=hidden: only the FMI functions (FMI2_Export / FMI3_Export) are exported, so the
# internal symbols (model_*, fmu_*, zoh_*) of two FMUs in one process never bind to each other.
# -ffp-contract=off: no fused multiply-add where the C has a * b + c (clang fuses by default on
# aarch64), so every platform rounds the same operations the same way
C_FLAGS = ("-std=c99", "-O2", "-ffp-contract=off", "-fPIC", "-fvisibility=hidden", "-Wall", "-Wextra",
           "-Werror", "-shared")
_ZIP_DATE = (2024, 1, 1, 0, 0, 0)        # fixed timestamps: identical inputs give identical FMUs
NATIVE = "native"


def fmi_headers_dir() -> Path:
    """fmpy's c-code folder (fmi2Functions.h, fmi3Functions.h, ...)."""
    import fmpy
    path = Path(fmpy.__file__).resolve().parent / "c-code"
    if not (path / "fmi2Functions.h").is_file():
        raise BuildError(f"the FMI headers are missing from the installed fmpy ({path})")
    return path


def c_compiler() -> list[str]:
    """The system C compiler command ($CC, else `cc`); BuildError if it is not on PATH."""
    return system_compiler()


def binary_folder(fmi_version: int) -> str:
    """The binary folder of this machine (FMI 2 `linux64`, FMI 3 `x86_64-linux`, ...)."""
    return native_folder(fmi_version)


CACHE_ENV = "LPVFMU_CACHE_DIR"


def object_cache_dir() -> Path | None:
    """Where compiled objects (the FMI wrappers, the components' cores, by content) are kept:
    $LPVFMU_CACHE_DIR (empty: no cache), else $XDG_CACHE_HOME/lpvfmu/objects, else
    ~/.cache/lpvfmu/objects."""
    override = os.environ.get(CACHE_ENV)
    if override is not None:
        return Path(override) if override.strip() else None
    base = os.environ.get("XDG_CACHE_HOME", "").strip()
    return (Path(base) if base else Path.home() / ".cache") / "lpvfmu" / "objects"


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


def _shared_object_key(chain: Toolchain, flags, sources_dir: Path, name: str) -> str:
    """Hash of what the object of `name` depends on: the compiler and its target, the flags
    (the glibc pins among them, by content), the source and the headers it includes."""
    digest = hashlib.sha256()
    for part in (chain.identity, " ".join(flags), name):
        digest.update(part.encode() + b"\0")
    for path in _included_files(sources_dir / name, [sources_dir, fmi_headers_dir()]):
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()[:40]


def _run_compiler(jobs, cwd: Path | None = None) -> list[tuple[str, int, str]]:
    """Run the (name, command) jobs in parallel in `cwd`: [(name, returncode, output)]."""
    running = [(name, subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                       cwd=cwd))
               for name, cmd in jobs]
    results = []
    try:
        for name, proc in running:
            out, _ = proc.communicate(timeout=600)
            results.append((name, proc.returncode, out))
    finally:
        for _, proc in running:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    return results


class _Compilation:
    """One binary for one target: the tool chain, its flags and a private work folder. The
    compiler runs there on a copy of the sources, and every file it is given is named relative
    to it (the FMI headers aside): no temporary path reaches the binary (zig's Mach-O linker
    hashes its inputs' paths into the dylib's UUID, a dylib's install name is its output name),
    and zig's side files (a DLL's import library) stay out of the FMU."""

    SOURCES = "src"          # the copy of the FMU's sources/, relative to the work folder

    def __init__(self, target: Target | None, work: Path, sources_dir: Path):
        self.target, self.work = target, work
        shutil.copytree(sources_dir, work / self.SOURCES)
        self.chain = toolchain(target)
        self.key_flags = [f for f in C_FLAGS if f != "-shared"] + list(self.chain.compile_flags)
        self.compile_flags = list(self.key_flags)
        if self.chain.glibc_pins:
            (work / "lpvfmu_glibc_floor.h").write_text(self.chain.glibc_pins, encoding="utf-8")
            self.compile_flags += ["-include", "lpvfmu_glibc_floor.h"]
        native = target is None or target == host_target()
        self.label = "" if native else f" for {target.name}"
        self.cache_tag = "native" if target is None else target.name

    def command(self, *args) -> list[str]:
        return list(self.chain.command) + list(args)


def _shared_object(comp: _Compilation, include, sources_dir: Path, name: str) -> tuple[Path, list | None]:
    """The object of the component-independent source `name`: (path, None) when the cache
    holds it, else (path to write, the command that compiles it). Cache entries are written to
    a temporary file and os.replace'd, so concurrent builds never see a partial object."""
    cache = object_cache_dir()
    source = f"{comp.SOURCES}/{name}"
    if cache is not None:
        key = _shared_object_key(comp.chain, comp.key_flags, sources_dir, name)
        cached = cache / f"{Path(name).stem}-{comp.cache_tag}-{key}.o"
        if cached.is_file():
            return cached, None
        try:
            cache.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{cached.name}.", suffix=".tmp", dir=cache)
            os.close(fd)
        except OSError:
            cache = None                 # not writable: compile into the work folder
        else:
            return cached, comp.command(*comp.compile_flags, *include, "-c", source, "-o", tmp)
    obj = comp.work / (Path(name).stem + ".shared.o")
    return obj, comp.command(*comp.compile_flags, *include, "-c", source, "-o", str(obj))


def compile_binary(sources_dir: Path, source_files, target: Path, shared_sources=(), *,
                   platform: Target | None | str = NATIVE) -> None:
    """Compile the listed sources into the shared library `target` for `platform` (a Target
    of generator.platforms, or "native": this machine).

    Sources listed in `shared_sources` do not depend on the component (the FMI wrapper, a
    controller's zoh.c): their object comes from the user cache (object_cache_dir) when it holds
    one for this compiler and target, these flags and these exact sources and included headers.
    The component's own sources are cached the same way (by content: a repeated design compiles
    nothing); the missing objects are compiled in parallel, into the cache, then linked. A cached object that
    does not link is dropped from the cache and compiled again. The library is stripped."""
    platform = host_target() if platform == NATIVE else platform
    target = Path(target)
    with tempfile.TemporaryDirectory(prefix="lpvfmu-cc-") as work:
        comp = _Compilation(platform, Path(work), Path(sources_dir))
        try:
            cached = _compile_binary(comp, Path(sources_dir), source_files, target, shared_sources)
            if cached:      # a cached object did not link (e.g. damaged): compile everything afresh
                for obj in cached:
                    obj.unlink(missing_ok=True)
                _compile_binary(comp, Path(sources_dir), source_files, target, shared_sources, retry=False)
        except OSError as exc:
            raise BuildError(f"cannot run the C compiler '{comp.chain.command[0]}': {exc}") from None
        except subprocess.TimeoutExpired:
            raise BuildError(f"compiling {target.stem}{comp.label} timed out") from None
        shutil.move(str(comp.work / target.name), str(target))


def _compile_binary(comp: _Compilation, sources_dir: Path, source_files, target: Path, shared_sources,
                    retry=True) -> list[Path]:
    """One attempt of compile_binary; returns the cached objects to drop when linking them
    failed and `retry` is set (else raises BuildError). Links to comp.work / target.name.

    Every translation unit not in the cache is compiled to an object (in parallel), then the
    objects are linked under fixed relative names: the same link whether an object came from
    the cache or not, so the bytes of the binary depend on neither the cache nor the folders."""
    include = ["-I", comp.SOURCES, "-I", str(fmi_headers_dir())]
    own = [name for name in source_files if name not in shared_sources]
    shared = [name for name in source_files if name in shared_sources]
    objects, jobs, pending = [], [], []          # pending: (cache path, temporary file written)
    for name in shared:
        obj, command = _shared_object(comp, include, sources_dir, name)
        objects.append(obj)
        if command is not None:
            jobs.append((name, command))
            pending.append((obj, Path(command[-1])))
    # the component's own sources (its model core) are cached by content too: a generate that
    # repeats a design (same model, options, gamma and matrices) compiles nothing; they are
    # linked under their own names in their own place, cached or not (the same link)
    own_objects = [f"{Path(name).stem}.o" for name in own]
    own_cached = []                              # (cached object, its link name)
    for name, link_name in zip(own, own_objects):
        obj, command = _shared_object(comp, include, sources_dir, name)
        if obj == comp.work / (Path(name).stem + ".shared.o"):     # no cache: compile in place
            jobs.append((name, comp.command(*comp.compile_flags, *include, "-c",
                                            f"{comp.SOURCES}/{name}", "-o", link_name)))
            continue
        own_cached.append((obj, link_name))
        if command is not None:
            jobs.append((name, command))
            pending.append((obj, Path(command[-1])))
    hits = [obj for obj in objects + [o for o, _ in own_cached]
            if obj not in {final for final, _ in pending}]
    try:
        results = _run_compiler(jobs, cwd=comp.work)
        for (_, code, _), (final, written) in zip(results, pending):
            if code == 0 and written != final:
                os.replace(written, final)          # atomic: concurrent builds see whole objects
        for name, code, out in results:
            if code != 0:
                raise BuildError(f"compiling {name} of {target.stem}{comp.label} failed: {_first_error(out)}")
        for obj, link_name in own_cached:
            shutil.copyfile(obj, comp.work / link_name)
        linked = []
        for obj, name in zip(objects, shared):
            linked.append(f"{Path(name).stem}.shared.o")
            if obj != comp.work / linked[-1]:
                shutil.copyfile(obj, comp.work / linked[-1])
        link = comp.command(*C_FLAGS, *comp.chain.link_flags, *own_objects, *linked, "-o", target.name, "-lm")
        (_, code, out), = _run_compiler([("link", link)], cwd=comp.work)
        if code != 0:
            if retry and hits:
                return hits
            raise BuildError(f"linking {target.name}{comp.label} failed: {_first_error(out)}")
        return []
    finally:
        for final, written in pending:
            if written != final and written.exists():
                written.unlink()


def _first_error(text: str) -> str:
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    return next((ln for ln in lines if "error" in ln.lower()), lines[0] if lines else "no compiler output")


def build_binaries(sources_dir: Path, source_files, shared_sources, model_identifier: str,
                   fmi_version: int, binaries_dir: Path, platforms=(NATIVE,)) -> dict[str, Path]:
    """Compile the sources for every folder of `platforms` (see platforms.resolve_platforms)
    into `binaries_dir`/<folder>/<model_identifier><ext>, checked by platforms.check_binary.
    The targets are compiled in parallel; FMI 2 `darwin64` is one universal x86_64 + arm64
    dylib. Returns {folder: path}."""
    folders = resolve_platforms(platforms, fmi_version)
    jobs = [(folder, t) for folder in folders for t in folder_targets(folder, fmi_version)]
    for _, t in jobs:
        toolchain(t)                 # a missing compiler fails before anything is compiled
    with tempfile.TemporaryDirectory(prefix="lpvfmu-slices-") as tmp:
        def compile_one(job):
            folder, t = job
            ext = t.extension if t is not None else _native_extension()
            out = Path(tmp) / (t.name if t is not None else NATIVE) / (model_identifier + ext)
            out.parent.mkdir()
            compile_binary(sources_dir, source_files, out, shared_sources, platform=t)
            if t is not None and t.os == "darwin":      # zig's nondeterministic bytes, see there
                out.write_bytes(normalize_macho_image(out.read_bytes()))
            return out
        workers = max(1, min(len(jobs), os.cpu_count() or 1))
        with concurrent.futures.ThreadPoolExecutor(max_workers=workers) as pool:
            slices = list(pool.map(compile_one, jobs))
        written = {}
        for folder in folders:
            parts = [path for (f, _), path in zip(jobs, slices) if f == folder]
            binary = binaries_dir / folder / parts[0].name
            binary.parent.mkdir(parents=True, exist_ok=True)
            if len(parts) == 1:
                shutil.move(str(parts[0]), str(binary))
            else:
                binary.write_bytes(universal_macho([p.read_bytes() for p in parts]))
            check_binary(binary, folder, fmi_version, fmi_headers_dir())
            written[folder] = binary
    return written


def _native_extension() -> str:
    import fmpy
    return fmpy.sharedLibraryExtension


def host_library(source: Path, name: str, libs=()) -> Path:
    """A self-contained C file (e.g. the compiled co-simulation runner) as a shared library for
    this machine, with the FMUs' compiler, flags (warnings as errors) and FMI headers, kept in
    the object cache (object_cache_dir(); key: the compiler, the flags, the source and the
    headers it includes) and written there atomically; without a usable cache, in a temporary
    folder of this process. BuildError when it does not compile."""
    chain = toolchain(None)
    flags = list(C_FLAGS)
    include = ["-I", str(fmi_headers_dir())]
    digest = hashlib.sha256()
    for part in (chain.identity, " ".join(flags + list(libs)), name):
        digest.update(part.encode() + b"\0")
    for path in _included_files(source, [fmi_headers_dir()]):
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    lib_name = f"{name}-{digest.hexdigest()[:40]}{_native_extension()}"
    cache = object_cache_dir()
    for folder in ([cache] if cache is not None else []) + [None]:
        if folder is None:
            folder = Path(tempfile.mkdtemp(prefix="lpvfmu-host-library-"))
        target = folder / lib_name
        if target.is_file():
            return target
        try:
            folder.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{lib_name}.", suffix=".tmp", dir=folder)
            os.close(fd)
        except OSError:
            continue                     # not writable: the next folder
        try:
            proc = subprocess.run(list(chain.command) + flags + include + [str(source), "-o", tmp,
                                  *libs], capture_output=True, text=True, timeout=600)
        except (OSError, subprocess.TimeoutExpired) as exc:
            Path(tmp).unlink(missing_ok=True)
            raise BuildError(f"cannot compile {source.name}: {exc}") from None
        if proc.returncode != 0:
            Path(tmp).unlink(missing_ok=True)
            raise BuildError(f"{source.name} does not compile: "
                             f"{_first_error(proc.stdout + proc.stderr)}")
        os.replace(tmp, target)          # atomic: a concurrent process sees a whole library
        return target
    raise BuildError(f"no writable folder for the compiled {name}")  # pragma: no cover


def build_fmu(sources: FmuSources, out_path: Path, *, platforms=(NATIVE,)) -> Path:
    """Compile, zip and validate `sources` into the FMU `out_path` (written atomically), with
    binaries for `platforms`: "native" (default), "all", or binary folder names (FMI 2
    linux64, win64, darwin64; FMI 3 x86_64-linux, aarch64-linux, x86_64-windows,
    x86_64-darwin, aarch64-darwin), as a comma-separated string or a sequence."""
    from fmpy.validation import validate_fmu

    out_path = Path(out_path)
    folders = resolve_platforms(platforms, sources.fmi_version)     # bad names: before any work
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
        build_binaries(root / "sources", sources.source_files, sources.shared_sources,
                       sources.model_identifier, sources.fmi_version, root / "binaries", folders)
        notes = root / "documentation" / "binaries.txt"
        notes.parent.mkdir(exist_ok=True)
        notes.write_text(describe_binaries(folders, sources.fmi_version), encoding="utf-8")

        fd, tmp_name = tempfile.mkstemp(prefix=f".{out_path.name}.", suffix=".tmp", dir=out_dir)
        os.close(fd)
        tmp_fmu = Path(tmp_name)
        try:
            _zip_folder(root, tmp_fmu)
            problems = validate_fmu(str(tmp_fmu))
            if problems:
                raise BuildError(f"{out_path.name} fails fmpy's validation: {problems[0].strip().splitlines()[0]}"
                                 + (f" (+{len(problems) - 1} more)" if len(problems) > 1 else ""))
            os.chmod(tmp_fmu, 0o666 & ~_umask())         # mkstemp made it 0600
            os.replace(tmp_fmu, out_path)
        finally:
            if tmp_fmu.exists():
                tmp_fmu.unlink()
    return out_path


def _umask() -> int:
    """The process umask, read without changing it where the OS shows it (Linux): setting it
    to read it back would race with other threads creating files."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            return next(int(line.split()[1], 8) for line in f if line.startswith("Umask:"))
    except (OSError, StopIteration, ValueError, IndexError):
        mask = os.umask(0o022)
        os.umask(mask)
        return mask


def _zip_folder(root: Path, target: Path) -> None:
    """Every file under `root`, sorted, with fixed timestamps and Unix mode -rw-r--r-- (regular
    file type bits included, so unzip/zipinfo see files, not unknown entries)."""
    with zipfile.ZipFile(target, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for path in sorted(p for p in root.rglob("*") if p.is_file()):
            info = zipfile.ZipInfo(path.relative_to(root).as_posix(), date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.create_system = 3                      # Unix: external_attr holds st_mode
            info.external_attr = (stat.S_IFREG | 0o644) << 16
            zf.writestr(info, path.read_bytes())


def build_plant_fmu(plant: Plant, out_path: Path, *, fmi_version: int = DEFAULT_FMI_VERSION,
                    model_source: str | None = None, platforms=(NATIVE,)) -> Path:
    """The plant FMU: inputs u and d_in, outputs y and the states, parameters from the model.
    `platforms` as in build_fmu."""
    return build_fmu(generate_plant_sources(plant, fmi_version, model_source), out_path,
                     platforms=platforms)


def build_controller_fmu(controller: RealizedController, plant: Plant, out_path: Path, *,
                         fmi_version: int = DEFAULT_FMI_VERSION, model_source: str | None = None,
                         platforms=(NATIVE,)) -> Path:
    """The controller FMU: inputs r and y, outputs u, rho and rho_clipped. `platforms` as in
    build_fmu."""
    return build_fmu(generate_controller_sources(controller, plant, fmi_version, model_source), out_path,
                     platforms=platforms)


def build_gain_fmu(out_path: Path, *, fmi_version: int = DEFAULT_FMI_VERSION, platforms=(NATIVE,)) -> Path:
    """A trivial FMU (y = k u) built the same way: the baseline of the doStep benchmark."""
    return build_fmu(generate_gain_sources(fmi_version), out_path, platforms=platforms)
