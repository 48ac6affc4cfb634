"""The platforms an FMU carries binaries for, the C compiler that builds each, and the checks
every built binary must pass.

FMI 2 folders: `linux64`, `win64`, `darwin64` (a universal x86_64 + arm64 dylib: FMI 2 has no
folder for Apple silicon, and importers there load `darwin64`). FMI 3 folders: `x86_64-linux`,
`aarch64-linux`, `x86_64-windows`, `x86_64-darwin`, `aarch64-darwin`.

The host's own platform ("native") is built by the system C compiler ($CC, else `cc`); every
other platform by `zig cc` (the `ziglang` package, `pip install lpvfmu[cross]`, or `zig` on
PATH), with the same flags and warnings as errors. Linux binaries need at most glibc 2.17:
zig links against 2.17 stubs; the system compiler gets `.symver` pins of the math functions
that newer glibc versioned again (pow@GLIBC_2.29 -> pow@GLIBC_2.2.5), found in the host's own
libm/libc. Every binary is checked after linking (check_binary).

    >>> resolve_platforms("all", 2)                                   # doctest: +SKIP
    ('linux64', 'win64', 'darwin64')
"""

from __future__ import annotations

import functools
import hashlib
import os
import re
import shlex
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

from ..errors import BuildError, LibraryFormatError
from .shared_library import elf_symbol_definitions, glibc_version, read_library

GLIBC_FLOOR = (2, 17)           # RHEL/CentOS 7; also the first glibc for aarch64
MACOS_MIN = {"x86_64": "10.15", "aarch64": "11.0"}     # 11.0: the first macOS on Apple silicon
#: symbols the Mach-O linker defines in every dylib (the image's own header); dyld resolves
#: them per image (two-level namespace), so they never bind across FMUs
MACHO_LINKER_SYMBOLS = frozenset({"_mh_dylib_header", "__dso_handle"})


@dataclass(frozen=True)
class Target:
    """One operating system + architecture a binary is compiled for."""

    name: str                   # the FMI 3 platform tuple, e.g. 'x86_64-windows'
    os: str                     # 'linux', 'windows', 'darwin'
    machine: str                # 'x86_64', 'aarch64'
    zig_target: str             # the -target of zig cc
    extension: str              # '.so', '.dll', '.dylib'

    @property
    def format(self) -> str:
        return {"linux": "elf", "windows": "pe", "darwin": "macho"}[self.os]


TARGETS = {t.name: t for t in (
    Target("x86_64-linux", "linux", "x86_64", "x86_64-linux-gnu.%d.%d" % GLIBC_FLOOR, ".so"),
    Target("aarch64-linux", "linux", "aarch64", "aarch64-linux-gnu.%d.%d" % GLIBC_FLOOR, ".so"),
    Target("x86_64-windows", "windows", "x86_64", "x86_64-windows-gnu", ".dll"),
    Target("x86_64-darwin", "darwin", "x86_64", f"x86_64-macos.{MACOS_MIN['x86_64']}", ".dylib"),
    Target("aarch64-darwin", "darwin", "aarch64", f"aarch64-macos.{MACOS_MIN['aarch64']}", ".dylib"),
)}
#: binary folder -> the targets whose code it holds (several: one universal Mach-O file)
FOLDERS = {
    2: {"linux64": ("x86_64-linux",), "win64": ("x86_64-windows",),
        "darwin64": ("x86_64-darwin", "aarch64-darwin")},
    3: {name: (name,) for name in TARGETS},
}
_FMI2_NAME = {"x86_64-linux": "linux64", "x86_64-windows": "win64", "x86_64-darwin": "darwin64",
              "aarch64-darwin": "darwin64"}


def host_target() -> Target | None:
    """The Target of this machine, None when it is none of TARGETS (then "native" builds the
    folder fmpy names for it, with the system compiler and without architecture checks)."""
    import fmpy
    return TARGETS.get(fmpy.platform_tuple)


def native_folder(fmi_version: int) -> str:
    import fmpy
    return fmpy.platform if fmi_version == 2 else fmpy.platform_tuple


def resolve_platforms(platforms, fmi_version: int) -> tuple[str, ...]:
    """The binary folders named by `platforms`: 'native', 'all', folder names of either FMI
    version (linux64 = x86_64-linux, ...), as one comma-separated string or a sequence of them.
    In FMI 2, x86_64-darwin and aarch64-darwin both name the universal `darwin64`; aarch64-linux
    has no FMI 2 folder. Ordered as in FOLDERS, the native folder where it falls."""
    items = [platforms] if isinstance(platforms, str) else list(platforms)
    words = [w.strip() for item in items for w in str(item).split(",") if w.strip()]
    if not words:
        raise BuildError("platforms: empty list (use native, all, or folder names)")
    native = native_folder(fmi_version)
    known = FOLDERS[fmi_version]
    chosen = set()
    for word in words:
        if word == "native":
            chosen.add(native)
        elif word == "all":
            chosen.update(known)
        elif word in known or word == native:
            chosen.add(word)
        elif fmi_version == 2 and word in _FMI2_NAME:
            chosen.add(_FMI2_NAME[word])
        elif fmi_version == 3 and word in FOLDERS[2]:
            chosen.update(FOLDERS[2][word])
        else:
            hint = " (FMI 2 has no folder for it; FMI 3 has)" if word in TARGETS else ""
            raise BuildError(f"platforms: unknown FMI {fmi_version} platform '{word}'{hint}; use native, "
                             f"all, or a comma-separated list of {', '.join(known)}")
    order = list(known) + ([native] if native not in known else [])
    return tuple(f for f in order if f in chosen)


def check_platforms(platforms, fmi_version: int) -> tuple[str, ...]:
    """resolve_platforms, and BuildError now (before any synthesis) when a compiler it needs
    is missing."""
    folders = resolve_platforms(platforms, fmi_version)
    for folder in folders:
        for target in folder_targets(folder, fmi_version):
            toolchain(target)
    return folders


def folder_targets(folder: str, fmi_version: int) -> tuple[Target | None, ...]:
    """The targets compiled into `folder` (None: an unknown native host)."""
    names = FOLDERS[fmi_version].get(folder)
    if names is None:
        return (host_target(),)
    return tuple(TARGETS[n] for n in names)


# ---- tool chains ----------------------------------------------------------------------------

@dataclass(frozen=True)
class Toolchain:
    """How one target is compiled: the compiler command and the flags added to the common
    ones; `identity` names the compiler for the object cache (a new compiler, new entries)."""

    command: tuple[str, ...]
    compile_flags: tuple[str, ...]      # besides the common C flags (e.g. the glibc pins)
    link_flags: tuple[str, ...]         # strip: the FMU carries its sources, not symbols
    identity: str
    glibc_pins: str = ""                # header text force-included (-include) when not empty


def system_compiler() -> list[str]:
    """The C compiler command: $CC if set, else `cc`; BuildError if it is not on PATH."""
    command = shlex.split(os.environ.get("CC", "").strip() or "cc")
    if shutil.which(command[0]) is None:
        raise BuildError(f"no C compiler: '{command[0]}' is not on PATH (install cc/gcc or set CC)")
    return command


def zig_executable() -> str | None:
    """The zig of the `ziglang` package, else `zig` on PATH, else None."""
    try:
        import ziglang
    except ImportError:
        return shutil.which("zig")
    exe = Path(ziglang.__file__).resolve().parent / ("zig.exe" if os.name == "nt" else "zig")
    return str(exe) if exe.is_file() else shutil.which("zig")


def _file_identity(command: list[str]) -> str:
    """The command and the file it runs (path, size, mtime), without running it."""
    exe = shutil.which(command[0])
    try:
        real = os.path.realpath(exe)
        st = os.stat(real)
        stamp = f"{real}:{st.st_size}:{st.st_mtime_ns}"
    except (OSError, TypeError):
        stamp = "?"
    return "\0".join(list(command) + [stamp])


def toolchain(target: Target | None) -> Toolchain:
    """The tool chain of `target`: the system compiler for the host, zig cc for the others."""
    strip = ("-s",) + (("-Wl,-x",) if target is not None and target.os == "darwin" else ())
    if target is None or target == host_target():
        cc = system_compiler()
        pins = glibc_pin_header(tuple(cc)) if target is not None and target.os == "linux" else ""
        identity = _file_identity(cc) + "\0" + hashlib.sha256(pins.encode()).hexdigest()
        return Toolchain(tuple(cc), (), strip, identity, pins)
    zig = zig_executable()
    if zig is None:
        raise BuildError(f"building for {target.name} needs zig: pip install ziglang "
                         f"(or lpvfmu[cross]), or put zig on PATH")
    command = (zig, "cc", "-target", target.zig_target)
    return Toolchain(command, (), strip, _file_identity(list(command)))


@functools.lru_cache(maxsize=None)
def glibc_pin_header(cc: tuple[str, ...]) -> str:
    """`.symver` directives that bind every libm/libc function the host glibc versioned again
    after GLIBC_FLOOR to its newest version not above the floor (pow@GLIBC_2.29 ->
    pow@GLIBC_2.2.5 on x86_64): the same code, callable on older glibc. Empty when the compiler
    does not link against a glibc it can name (musl, a cross compiler)."""
    pins = {}
    for lib in ("libm.so.6", "libc.so.6"):
        try:
            out = subprocess.run(list(cc) + [f"-print-file-name={lib}"], capture_output=True,
                                 text=True, timeout=30).stdout.strip()
        except (OSError, subprocess.TimeoutExpired):
            return ""
        if not os.path.isabs(out) or not os.path.isfile(out):
            continue
        try:
            definitions = elf_symbol_definitions(Path(out).read_bytes())
        except (OSError, LibraryFormatError, StopIteration):
            continue
        for name, versions in definitions.items():
            default = [glibc_version(v) for v, is_default in versions if is_default]
            if not default or default[0] is None or default[0] <= GLIBC_FLOOR:
                continue
            older = [(glibc_version(v), v) for v, _ in versions
                     if glibc_version(v) is not None and glibc_version(v) <= GLIBC_FLOOR]
            if older and re.fullmatch(r"[A-Za-z_]\w*", name):
                pins[name] = max(older)[1]
    lines = [f'__asm__(".symver {n},{n}@{v}");' for n, v in sorted(pins.items())]
    return ("/* lpvfmu: bind to glibc <= %d.%d symbol versions (generated from the host libm/libc) */\n"
            % GLIBC_FLOOR + "\n".join(lines) + "\n") if lines else ""


@functools.lru_cache(maxsize=None)
def compiler_version(command: tuple[str, ...]) -> str:
    """The first line of `cc --version` / `zig version` (for the FMU's documentation)."""
    zig = len(command) > 1 and command[1] == "cc" and Path(command[0]).stem == "zig"
    args = [command[0], "version"] if zig else list(command) + ["--version"]
    try:
        out = subprocess.run(args, capture_output=True, text=True, timeout=30).stdout.strip()
    except (OSError, subprocess.TimeoutExpired):
        out = ""
    first = out.splitlines()[0] if out else "unknown version"
    return f"zig cc {first}" if zig else first


_RUN_HERE = {      # how lpvfmu's own tests exercise each target (tests/test_platforms.py)
    "x86_64-linux": "run natively by lpvfmu's tests",
    "aarch64-linux": "run by lpvfmu's tests under qemu-user",
    "x86_64-windows": "run by lpvfmu's tests under Wine",
    "x86_64-darwin": "built, not run here: format, architecture and exports checked only",
    "aarch64-darwin": "built, not run here: format, architecture and exports checked only",
}


def describe_binaries(folders, fmi_version: int) -> str:
    """Plain text for documentation/binaries.txt: each binary folder, what it holds, the
    compiler and how it was checked."""
    lines = [f"Binaries of this FMU (FMI {fmi_version}), one per folder under binaries/.",
             "Each is the C in sources/ compiled with the same flags and warnings as errors",
             "(-std=c99 -O2 -ffp-contract=off -Wall -Wextra -Werror -fvisibility=hidden), stripped, and checked",
             "when it was built: format, architecture, exports (the FMI functions only), glibc <= %d.%d."
             % GLIBC_FLOOR,
             ""]
    for folder in folders:
        for target in folder_targets(folder, fmi_version):
            if target is None:
                lines.append(f"{folder}: this build machine's platform; {compiler_version(tuple(system_compiler()))}")
                continue
            chain = toolchain(target)
            what = {"linux": "ELF shared object, glibc >= %d.%d" % GLIBC_FLOOR,
                    "windows": "DLL (Universal C Runtime)",
                    "darwin": f"dylib, macOS >= {MACOS_MIN[target.machine]}"}[target.os]
            part = " (one slice of a universal binary)" if len(FOLDERS[fmi_version].get(folder, ())) > 1 else ""
            lines.append(f"{folder}: {target.machine} {target.os} {what}{part}; "
                         f"{compiler_version(chain.command)}; {_RUN_HERE[target.name]}")
    return "\n".join(lines) + "\n"


# ---- checks of a built binary ----------------------------------------------------------------

@functools.lru_cache(maxsize=None)
def fmi_function_names(fmi_version: int, headers_dir: str) -> frozenset[str]:
    """Every function the FMI header of `fmi_version` declares for export."""
    text = (Path(headers_dir) / f"fmi{fmi_version}Functions.h").read_text(encoding="utf-8")
    return frozenset(re.findall(rf"FMI{fmi_version}_Export\s+\w+\s+(fmi{fmi_version}\w+)\s*;", text))


def check_binary(path: Path, folder: str, fmi_version: int, headers_dir: Path) -> None:
    """BuildError unless the binary at `path` is a stripped shared library for the targets of
    `folder`, exports FMI functions only and (Linux) needs glibc <= GLIBC_FLOOR."""
    targets = [t for t in folder_targets(folder, fmi_version) if t is not None]
    if not targets:
        return                               # an unknown host: nothing to compare against
    try:
        slices = read_library(path)
    except LibraryFormatError as exc:
        raise BuildError(f"{path.name} ({folder}) is not a shared library: {exc}") from None
    where = f"{path.name} ({folder})"
    got = sorted((s.format, s.machine) for s in slices)
    want = sorted((t.format, t.machine) for t in targets)
    if got != want:
        raise BuildError(f"{where} is built for {got}, not {want}")
    allowed = fmi_function_names(fmi_version, str(headers_dir))
    for s in slices:
        extra = sorted(s.exports - allowed - (MACHO_LINKER_SYMBOLS if s.format == "macho" else set()))
        if extra:
            raise BuildError(f"{where} exports non-FMI symbols: {', '.join(extra[:5])}")
        if not s.stripped:
            raise BuildError(f"{where} is not stripped")
        newer = sorted(f"{n}@{v}" for n, v in s.symbol_versions
                       if (glibc_version(v) or (0,)) > GLIBC_FLOOR)
        if newer:
            raise BuildError(f"{where} needs {', '.join(newer)}, newer than glibc %d.%d (the oldest "
                             "glibc the Linux binaries support)" % GLIBC_FLOOR)

