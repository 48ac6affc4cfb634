"""Binaries for every desktop platform in one FMU (--platforms all), portable Linux binaries,
and runs of the foreign binaries where this machine can run them.

* Every binary: the right format and architecture, exports only the FMI functions (the same
  set on every platform), stripped, read by our own readers (generator.fmu.shared_library) and,
  where installed, by binutils / LLVM, which must agree.
* Linux: no symbol version above GLIBC_2.17 (`objdump -T`), also for the native build with the
  system compiler (pow pinned to pow@GLIBC_2.2.5 instead of pow@GLIBC_2.29).
* The FMU: regular-file zip entries (-rw-r--r--), mode 0644 under umask 022, the same bytes for
  the same inputs whatever the state of the object cache.
* The win64 DLL under Wine and the aarch64-linux .so under qemu-user, driven by our C driver
  tests/drivers/fmi_run.c cross-compiled for those platforms, give the native outputs (1000
  steps with inputs) to 1e-12 relative; darwin binaries are checked, not run.
"""

from __future__ import annotations

import functools
import os
import re
import shutil
import stat
import struct
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import pytest
from drivers.build import compile_driver, fmu_run_arguments, input_values, parse_rows
from fmpy import read_model_description
from fmpy.validation import validate_fmu
from testkit import tools

from generator.errors import BuildError
from generator.fmu.build import CACHE_ENV, build_controller_fmu, build_plant_fmu, fmi_headers_dir
from generator.fmu.platforms import (
    FOLDERS,
    GLIBC_FLOOR,
    MACHO_LINKER_SYMBOLS,
    TARGETS,
    check_binary,
    fmi_function_names,
    glibc_pin_header,
    resolve_platforms,
    zig_executable,
)
from generator.fmu.shared_library import glibc_version, parse_library, read_library, universal_macho

KINDS = ["plant", "l2", "li2"]
_zig_missing = pytest.mark.skipif(zig_executable() is None, reason="zig not installed (pip install ziglang)")


def needs_zig(test):
    """Skipped without zig; slow (cross builds for every platform): left out of `-m "not slow"`."""
    return pytest.mark.slow(_zig_missing(test))
_HOST_GLIBC = tuple(int(p) for p in os.confstr("CS_GNU_LIBC_VERSION").split()[1].split(".")) \
    if sys.platform.startswith("linux") and "glibc" in os.confstr("CS_GNU_LIBC_VERSION") else None


class AllPlatforms:
    """The FMUs of each kind with binaries for every platform, built and unzipped once per module."""

    def __init__(self, work: Path, plant, controller_of):
        self.work, self.plant, self.controller_of = work, plant, controller_of

    def fmu(self, kind: str, fmi_version: int) -> Path:
        path = self.work / f"{kind}_fmi{fmi_version}_all.fmu"
        if not path.exists():
            if kind == "plant":
                build_plant_fmu(self.plant, path, fmi_version=fmi_version, platforms="all")
            else:
                build_controller_fmu(self.controller_of(kind), self.plant, path, fmi_version=fmi_version,
                                     platforms="all")
        return path

    def unzipped(self, kind: str, fmi_version: int) -> Path:
        folder = self.work / f"{kind}_fmi{fmi_version}_all"
        if not folder.exists():
            with zipfile.ZipFile(self.fmu(kind, fmi_version)) as zf:
                zf.extractall(folder)
        return folder

    def binaries(self, kind: str, fmi_version: int) -> dict[str, Path]:
        root = self.unzipped(kind, fmi_version) / "binaries"
        return {p.parent.name: p for p in root.glob("*/*")}


@pytest.fixture(scope="module")
def all_platforms(work_dir, duffing, controller_of) -> AllPlatforms:
    return AllPlatforms(Path(tempfile.mkdtemp(prefix="lpvfmu-all-", dir=work_dir)), duffing, controller_of)


# ---- platform names -------------------------------------------------------------------------

def test_platform_names_resolve_per_fmi_version():
    import fmpy
    assert resolve_platforms("native", 2) == (fmpy.platform,)
    assert resolve_platforms("native", 3) == (fmpy.platform_tuple,)
    assert resolve_platforms("all", 2) == ("linux64", "win64", "darwin64")
    assert resolve_platforms(["all"], 3) == tuple(TARGETS)
    # either version's names, in either version; aarch64-darwin is a slice of darwin64
    assert resolve_platforms("x86_64-windows,aarch64-darwin", 2) == ("win64", "darwin64")
    assert resolve_platforms("darwin64, win64", 3) == ("x86_64-windows", "x86_64-darwin", "aarch64-darwin")
    assert resolve_platforms(("native", "linux64"), 2) == ("linux64",)
    with pytest.raises(BuildError, match="FMI 2 has no folder"):
        resolve_platforms("aarch64-linux", 2)
    with pytest.raises(BuildError, match=r"unknown FMI 3 platform 'win32'.*x86_64-windows"):
        resolve_platforms("win32", 3)
    with pytest.raises(BuildError, match="empty"):
        resolve_platforms(" , ", 3)


def test_cli_rejects_a_bad_platform_before_synthesis(tmp_path, capsys):
    from generator.cli import main
    out = tmp_path / "out"
    assert main(["generate", "--platforms", "linux64,solaris", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lpvfmu: error: platforms: unknown FMI 2 platform 'solaris'")
    assert not out.exists()


def test_missing_zig_is_a_build_error_that_writes_nothing(tmp_path, monkeypatch, duffing):
    import generator.fmu.platforms as platforms
    monkeypatch.setattr(platforms, "zig_executable", lambda: None)
    with pytest.raises(BuildError, match="building for x86_64-windows needs zig: pip install ziglang"):
        build_plant_fmu(duffing, tmp_path / "p.fmu", platforms="win64")
    build_plant_fmu(duffing, tmp_path / "p.fmu")               # native needs no zig
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.fmu"]


# ---- what each binary is ---------------------------------------------------------------------

@needs_zig
@pytest.mark.parametrize("fmi_version", [2, 3])
@pytest.mark.parametrize("kind", KINDS)
def test_one_fmu_carries_every_platform_and_validates(kind, fmi_version, all_platforms):
    path = all_platforms.fmu(kind, fmi_version)
    assert validate_fmu(str(path)) == []
    md = read_model_description(str(path))
    ident = md.coSimulation.modelIdentifier
    ext = {"linux": ".so", "windows": ".dll", "darwin": ".dylib"}
    with zipfile.ZipFile(path) as zf:
        names = {n for n in zf.namelist() if n.startswith("binaries/")}
        notes = zf.read("documentation/binaries.txt").decode()
    expected = set()
    for folder, targets in FOLDERS[fmi_version].items():
        expected.add(f"binaries/{folder}/{ident}{ext[TARGETS[targets[0]].os]}")
    assert names == expected
    for folder in FOLDERS[fmi_version]:
        line = next(ln for ln in notes.splitlines() if ln.startswith(folder + ":"))
        assert ("built, not run here" in line) == ("darwin" in folder)


@needs_zig
@pytest.mark.parametrize("fmi_version", [2, 3])
@pytest.mark.parametrize("kind", KINDS)
def test_binaries_have_their_format_architecture_and_only_the_fmi_exports(kind, fmi_version, all_platforms):
    declared = fmi_function_names(fmi_version, str(fmi_headers_dir()))
    required = {f"fmi{fmi_version}{f}" for f in ("GetVersion", "FreeInstance", "DoStep", "Terminate",
                                                  "EnterInitializationMode", "ExitInitializationMode")}
    required.add("fmi2Instantiate" if fmi_version == 2 else "fmi3InstantiateCoSimulation")
    export_sets = []
    for folder, path in all_platforms.binaries(kind, fmi_version).items():
        slices = read_library(path)
        targets = [TARGETS[t] for t in FOLDERS[fmi_version][folder]]
        assert sorted((s.format, s.machine) for s in slices) == sorted((t.format, t.machine) for t in targets)
        for s in slices:
            exports = s.exports - (MACHO_LINKER_SYMBOLS if s.format == "macho" else set())
            assert required <= exports <= declared, (folder, sorted(exports - declared))
            export_sets.append(exports)
            assert s.stripped, folder
            if s.format == "pe":
                assert all(lib == "KERNEL32.dll" or lib.startswith("api-ms-win-crt-") for lib in s.libraries), \
                    s.libraries                               # no MinGW runtime DLL to ship
            elif s.format == "macho":
                assert s.libraries == ("/usr/lib/libSystem.B.dylib",)
                assert s.min_os == {"x86_64": "10.15", "aarch64": "11.0"}[s.machine]
                assert s.code_signature == (s.machine == "aarch64")    # Apple silicon loads signed code only
            else:
                assert set(s.libraries) <= {"libm.so.6", "libc.so.6"}, s.libraries
    assert all(e == export_sets[0] for e in export_sets)       # the same FMI functions everywhere


_tool = tools.which


@needs_zig
@pytest.mark.parametrize("fmi_version", [2, 3])
def test_our_readers_agree_with_binutils_and_llvm(fmi_version, all_platforms):
    """Our readers (used by the build's own checks) against objdump (ELF, PE) and llvm-nm
    (Mach-O, universal files included)."""
    objdump, llvm_nm, llvm_objdump = _tool("objdump"), _tool("llvm-nm"), _tool("llvm-objdump")
    if objdump is None:
        pytest.skip("needs objdump (binutils)")
    checked = set()
    for folder, path in all_platforms.binaries("li2", fmi_version).items():
        slices = read_library(path)
        if slices[0].format == "elf":
            tool = objdump if slices[0].machine == "x86_64" else llvm_objdump
            if tool is None:
                continue
            out = subprocess.run([tool, "-T", str(path)], capture_output=True, text=True, check=True).stdout
            defined, versions = set(), set()
            for line in out.splitlines():
                m = re.match(r"^[0-9a-f]{16} .{7} (\S+)\s+[0-9a-f]+\s+(?:\(?([\w.]+)\)?\s+)?(\S+)$", line)
                if m is None:
                    continue
                section, version, name = m.groups()
                if section == "*UND*":
                    if version and version.startswith("GLIBC_"):
                        versions.add((name, version))
                else:
                    defined.add(name)
            assert defined == slices[0].exports, folder
            assert versions == {v for v in slices[0].symbol_versions if v[1].startswith("GLIBC_")}, folder
        elif slices[0].format == "pe":
            out = subprocess.run([objdump, "-p", str(path)], capture_output=True, text=True, check=True).stdout
            table = out.split("[Ordinal/Name Pointer] Table", 1)[1].split("\n\n", 1)[0]
            names = set(re.findall(r"\]\s+(\w+)\s*$", table, re.MULTILINE))
            assert names == slices[0].exports, folder
            dlls = re.findall(r"^\s*DLL Name: (\S+)", out, re.MULTILINE)
            assert tuple(dlls) == slices[0].libraries
        else:
            if llvm_nm is None:
                continue
            out = subprocess.run([llvm_nm, "--arch=all", "-g", "--defined-only", str(path)],
                                 capture_output=True, text=True, check=True).stdout
            per_arch = re.split(r"\(for architecture (\w+)\):", out)
            def symbols(text):
                return set(re.findall(r"^[0-9a-f]+ [A-Za-z] _(\S+)$", text, re.MULTILINE))
            found = ({arch: symbols(body) for arch, body in zip(per_arch[1::2], per_arch[2::2])}
                     if len(per_arch) > 1 else {slices[0].machine: symbols(out)})
            by_arch = {"x86_64": "x86_64", "arm64": "aarch64", "aarch64": "aarch64"}
            assert {by_arch[a]: names for a, names in found.items()} == {s.machine: set(s.exports) for s in slices}
        checked.add(slices[0].format)
    missing = {"elf", "pe", "macho"} - checked
    if missing:
        pytest.skip(f"checked {sorted(checked)}; no tool here to read {sorted(missing)} (llvm-nm/llvm-objdump)")


def test_universal_file_round_trips_through_our_reader():
    def thin(cpu, payload):          # a minimal 64-bit Mach-O dylib header, no load commands
        import struct
        return struct.pack("<IIIIIIII", 0xFEEDFACF, cpu, 0, 6, 0, 0, 0, 0) + payload
    fat = universal_macho([thin(0x0100000C, b"arm"), thin(0x01000007, b"x86")])
    assert [s.machine for s in parse_library(fat)] == ["x86_64", "aarch64"]   # x86_64 first, as lipo
    assert fat.index(b"arm") - 32 == 16384 and fat.index(b"x86") - 32 == 4096   # page-aligned slices


# ---- portable Linux binaries -------------------------------------------------------------------

def _objdump_glibc_versions(path: Path) -> set[str]:
    out = subprocess.run(["objdump", "-T", str(path)], capture_output=True, text=True, check=True).stdout
    return set(re.findall(r"\bGLIBC_[0-9.]+", out))


@pytest.mark.skipif(shutil.which("objdump") is None, reason="needs objdump (binutils)")
@pytest.mark.parametrize("fmi_version", [2, 3])
def test_native_linux_binaries_need_glibc_2_17_at_most(fmi_version, tmp_path, duffing):
    """The default build (system compiler): the plant calls pow (x**7 in the model), which
    Debian 12's glibc offers as pow@@GLIBC_2.29; the build pins it to the 2.2.5 version."""
    path = build_plant_fmu(duffing, tmp_path / "plant.fmu", fmi_version=fmi_version)
    with zipfile.ZipFile(path) as zf:
        name, = [n for n in zf.namelist() if n.startswith("binaries/")]
        (tmp_path / "lib.so").write_bytes(zf.read(name))
    versions = _objdump_glibc_versions(tmp_path / "lib.so")
    assert versions and max(glibc_version(v) for v in versions) <= GLIBC_FLOOR, versions
    pow_version, = [v for n, v in read_library(tmp_path / "lib.so")[0].symbol_versions if n == "pow"]
    assert glibc_version(pow_version) <= GLIBC_FLOOR


@needs_zig
@pytest.mark.parametrize("fmi_version", [2, 3])
@pytest.mark.parametrize("kind", KINDS)
def test_every_linux_binary_needs_glibc_2_17_at_most(kind, fmi_version, all_platforms):
    for folder, path in all_platforms.binaries(kind, fmi_version).items():
        s, = [s for s in read_library(path) if s.format == "elf"] or [None]
        if s is None:
            continue
        versions = {v for _, v in s.symbol_versions if v.startswith("GLIBC_")}
        assert versions and max(glibc_version(v) for v in versions) <= GLIBC_FLOOR, (folder, versions)
        if s.machine == "x86_64" and shutil.which("objdump"):
            assert _objdump_glibc_versions(path) == versions


@pytest.mark.skipif(_HOST_GLIBC is None or _HOST_GLIBC < (2, 29), reason="needs a host glibc >= 2.29")
def test_check_binary_rejects_other_exports_and_newer_glibc(tmp_path):
    """Without the pins, gcc links pow@GLIBC_2.29: check_binary must refuse that binary, and one
    that exports a non-FMI function; the pin header the build generates names pow with a
    version <= 2.17."""
    folder = tmp_path / "linux64"
    folder.mkdir()

    def library(name):
        src = tmp_path / "p.c"
        src.write_text('#include <math.h>\n__attribute__((visibility("default"))) double %s(double x)'
                       ' { return pow(x, 7.5); }\n' % name)
        subprocess.run(["cc", "-O2", "-shared", "-fPIC", "-fvisibility=hidden", "-s", str(src), "-o",
                        str(folder / "p.so"), "-lm"], check=True)
        return folder / "p.so"

    with pytest.raises(BuildError, match=r"p\.so \(linux64\) exports non-FMI symbols: helper"):
        check_binary(library("helper"), "linux64", 2, fmi_headers_dir())
    lib = library("fmi2DoStep")
    assert ("pow", "GLIBC_2.29") in read_library(lib)[0].symbol_versions
    with pytest.raises(BuildError, match=r"p\.so \(linux64\) needs pow@GLIBC_2\.29, newer than glibc 2\.17"):
        check_binary(lib, "linux64", 2, fmi_headers_dir())
    pins = glibc_pin_header(("cc",))
    pinned = re.search(r'"\.symver pow,pow@(GLIBC_[0-9.]+)"', pins)
    assert pinned and glibc_version(pinned.group(1)) <= GLIBC_FLOOR


# ---- the FMU file -------------------------------------------------------------------------------

@needs_zig
def test_zip_entries_are_regular_files_with_mode_0644(all_platforms):
    path = all_platforms.fmu("plant", 3)
    with zipfile.ZipFile(path) as zf:
        for info in zf.infolist():
            assert info.create_system == 3 and info.external_attr >> 16 == stat.S_IFREG | 0o644, info.filename
    if shutil.which("zipinfo"):
        lines = subprocess.run(["zipinfo", str(path)], capture_output=True, text=True, check=True).stdout.splitlines()
        entries = [ln for ln in lines if re.match(r"^[-dl?][rwx-]{9} ", ln)]
        assert len(entries) == len(zf.infolist()) and all(ln.startswith("-rw-r--r-- ") for ln in entries)


def test_fmu_file_mode_follows_the_umask(tmp_path, duffing):
    old = os.umask(0o022)
    try:
        path = build_plant_fmu(duffing, tmp_path / "p.fmu")
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644


@needs_zig
@pytest.mark.parametrize("kind, fmi_version", [("plant", 2), ("li2", 3)])
def test_same_inputs_give_the_same_bytes_with_or_without_cache(kind, fmi_version, tmp_path, monkeypatch, duffing, controller_of, all_platforms):
    """Built into a fresh object cache, then with the cache warm, then with no cache at all:
    the same bytes each time (and the same as the session's build)."""
    def build(out):
        if kind == "plant":
            return build_plant_fmu(duffing, out, fmi_version=fmi_version, platforms="all")
        return build_controller_fmu(controller_of(kind), duffing, out, fmi_version=fmi_version,
                                    platforms="all")
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "cache"))
    first = build(tmp_path / "a" / "x.fmu").read_bytes()
    second = build(tmp_path / "b" / "x.fmu").read_bytes()
    monkeypatch.setenv(CACHE_ENV, "")
    third = build(tmp_path / "c" / "x.fmu").read_bytes()
    assert first == second == third == all_platforms.fmu(kind, fmi_version).read_bytes()
    # the cache holds one wrapper object per target (FMI 2 darwin64: two slices)
    entries = sorted(p.name for p in (tmp_path / "cache").iterdir())
    wrappers = [e for e in entries if e.startswith(f"fmi{fmi_version}Functions-")]
    targets = [t for names in FOLDERS[fmi_version].values() for t in names]
    assert sorted(e.split("-", 1)[1].rsplit("-", 1)[0] for e in wrappers) == sorted(targets)


@needs_zig
def test_arm64_darwin_binary_does_not_depend_on_zig_cache_or_link(tmp_path, monkeypatch, duffing, all_platforms):
    """zig's arm64 Mach-O linker leaves uninitialized indirect-symbol entries and hashes them
    into the UUID (generator.fmu.shared_library.normalize_macho_image): built with a fresh zig
    cache and a fresh object cache (a fresh link, other paths for every intermediate file), the
    dylib is the same bytes as the module's, linked in the session's zig cache (the module's
    build is the second build: a second fresh cache would cost another ~5 s build of zig's
    compiler_rt for aarch64-macos for the same comparison)."""
    session = all_platforms.binaries("plant", 3)["aarch64-darwin"].read_bytes()    # default caches
    monkeypatch.setenv("ZIG_GLOBAL_CACHE_DIR", str(tmp_path / "zig"))
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "objects"))
    fmu = build_plant_fmu(duffing, tmp_path / "out" / "p.fmu", fmi_version=3, platforms="aarch64-darwin")
    assert (tmp_path / "zig").is_dir() and any((tmp_path / "objects").iterdir())     # fresh caches, used
    with zipfile.ZipFile(fmu) as zf:
        name, = [n for n in zf.namelist() if n.startswith("binaries/aarch64-darwin/")]
        assert zf.read(name) == session


@needs_zig
@pytest.mark.parametrize("fmi_version", [2, 3])
def test_darwin_signature_and_indirect_symbols_are_consistent(fmi_version, all_platforms):
    """After normalize_macho_image: every page hash of the ad-hoc signature matches the page
    (so Apple silicon accepts the code), and every GOT / lazy-pointer slot names the import its
    bind information binds (llvm-objdump), LOCAL for the rest."""
    from generator.fmu.shared_library import _fix_indirect_symbols, macho_page_hashes
    llvm_objdump = _tool("llvm-objdump")
    for _folder, path in all_platforms.binaries("li2", fmi_version).items():
        data = path.read_bytes()
        if read_library(path)[0].format != "macho":
            continue
        offsets = [(0, len(data))] if data[:4] != b"\xca\xfe\xba\xbe" else \
            [struct.unpack_from(">II", data, 8 + 20 * i + 8) for i in range(struct.unpack_from(">I", data, 4)[0])]
        for start, size in offsets:
            image = data[start:start + size]
            hashes = macho_page_hashes(image)
            assert bool(hashes) == (image[4:8] == b"\x0c\x00\x00\x01")       # arm64 slices are signed
            assert all(image[p:p + len(h)] == h for p, h in hashes)
            fixed = bytearray(image)
            _fix_indirect_symbols(fixed)
            assert bytes(fixed) == image                                   # already consistent
        if llvm_objdump:
            for arch in ("x86_64", "arm64"):
                out = subprocess.run([llvm_objdump, "--macho", f"--arch={arch}", "--indirect-symbols", str(path)],
                                     capture_output=True, text=True).stdout
                if "Indirect symbols" not in out:
                    continue
                entries = re.findall(r"^0x[0-9a-f]+\s+(\S+)(?: (\S+))?$", out, re.MULTILINE)
                assert entries and all(index == "LOCAL" or name for index, name in entries), out
                assert "?" not in {name for _, name in entries}, out


# ---- running the foreign binaries -------------------------------------------------------------------

@pytest.fixture(scope="module")
def drivers_dir(work_dir):
    folder = Path(tempfile.mkdtemp(prefix="lpvfmu-drivers-", dir=work_dir))
    return folder


@functools.lru_cache(maxsize=None)
def _driver(folder: Path, target_name: str | None) -> Path:
    return compile_driver("fmi_run", folder, TARGETS[target_name] if target_name else None)


def _native_rows(all_platforms, kind, fmi_version, drivers_dir):
    fmu = all_platforms.fmu(kind, fmi_version)
    args = fmu_run_arguments(fmu)
    folder = "linux64" if fmi_version == 2 else "x86_64-linux"
    lib = all_platforms.binaries(kind, fmi_version)[folder]
    run = subprocess.run([str(_driver(drivers_dir, None))] + args.argv(str(lib)),
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stdout[-500:] + run.stderr[-500:]
    return args, parse_rows(run.stdout)


def _assert_equal_to_native(native, foreign, names):
    assert foreign.shape == native.shape == (1001, len(names))
    for j, name in enumerate(names):
        scale = np.max(np.abs(native[:, j]))
        assert np.all(np.isfinite(foreign[:, j])) and scale > 0, name
        deviation = np.max(np.abs(foreign[:, j] - native[:, j])) / scale
        assert deviation <= 1e-12, (name, deviation)


@needs_zig
@pytest.mark.parametrize("fmi_version", [2, 3])
@pytest.mark.parametrize("kind", ["plant", "li2"])
def test_native_driver_runs_the_sequence_fmpy_runs(kind, fmi_version, drivers_dir, all_platforms):
    """The driver itself: its native run equals the same call sequence through fmpy, bit for bit."""
    from fmpy.fmi2 import FMU2Slave
    from fmpy.fmi3 import FMU3Slave
    args, rows = _native_rows(all_platforms, kind, fmi_version, drivers_dir)
    md = read_model_description(str(all_platforms.fmu(kind, fmi_version)))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    ins = [int(item.split(":")[0]) for item in args.inputs.split(",")]
    outs = [vr[n] for n in args.output_names]
    u = input_values(args)
    cls = FMU2Slave if fmi_version == 2 else FMU3Slave
    fmu = cls(guid=md.guid, unzipDirectory=str(all_platforms.unzipped(kind, fmi_version)),
              modelIdentifier=md.coSimulation.modelIdentifier, instanceName="fmpy")
    fmu.instantiate()
    set_real = fmu.setReal if fmi_version == 2 else fmu.setFloat64
    get_real = fmu.getReal if fmi_version == 2 else fmu.getFloat64
    if fmi_version == 2:
        fmu.setupExperiment(startTime=0.0)
        set_real(ins, list(u[0]))
        fmu.enterInitializationMode()
    else:
        set_real(ins, list(u[0]))
        fmu.enterInitializationMode(startTime=0.0)
    fmu.exitInitializationMode()
    expected = [get_real(outs)]
    for k in range(1000):
        set_real(ins, list(u[k]))
        fmu.doStep(currentCommunicationPoint=k * 1e-3, communicationStepSize=1e-3)
        expected.append(get_real(outs))
    fmu.terminate()
    fmu.freeInstance()
    assert np.array_equal(np.array(expected), rows)


@needs_zig
@pytest.mark.needs_wine
@pytest.mark.parametrize("fmi_version", [2, 3])
@pytest.mark.parametrize("kind", KINDS)
def test_windows_binary_under_wine_equals_native(kind, fmi_version, drivers_dir, wine_prefix, all_platforms):
    args, native = _native_rows(all_platforms, kind, fmi_version, drivers_dir)
    folder = "win64" if fmi_version == 2 else "x86_64-windows"
    exe = _driver(drivers_dir, "x86_64-windows")
    lib = all_platforms.binaries(kind, fmi_version)[folder]
    env = dict(os.environ, WINEPREFIX=str(wine_prefix), WINEDEBUG="-all")
    run = subprocess.run([tools.wine(), str(exe)] + args.argv(str(lib)), capture_output=True, text=True,
                         timeout=300, env=env)
    assert run.returncode == 0, run.stdout[-500:] + run.stderr[-500:]
    _assert_equal_to_native(native, parse_rows(run.stdout), args.output_names)


@needs_zig
@pytest.mark.needs_qemu
@pytest.mark.parametrize("fmi_version", [3])
@pytest.mark.parametrize("kind", KINDS)
def test_aarch64_binary_under_qemu_equals_native(kind, fmi_version, drivers_dir, all_platforms):
    qemu, sysroot = tools.qemu_aarch64(), tools.aarch64_sysroot()
    args, native = _native_rows(all_platforms, kind, fmi_version, drivers_dir)
    exe = _driver(drivers_dir, "aarch64-linux")
    lib = all_platforms.binaries(kind, fmi_version)["aarch64-linux"]
    run = subprocess.run([qemu, "-L", sysroot, str(exe)] + args.argv(str(lib)), capture_output=True,
                         text=True, timeout=300)
    assert run.returncode == 0, run.stdout[-500:] + run.stderr[-500:]
    _assert_equal_to_native(native, parse_rows(run.stdout), args.output_names)


@pytest.fixture(scope="module")
def wine_prefix(work_dir):
    """A private Wine prefix for this test module, created here with one persistent
    wineserver (stopped at the end). Otherwise each `wine` call starts its own server, which
    inherits the call's stdout/stderr pipes and holds them open until it exits, idle, ~3 s
    later: every run waited ~2.5 s for the end of its output (measured: 2.5 s per run, 0.04 s
    with the server). The prefix's own processes (wineboot starts services.exe, ...) live as
    long as the server: they are started here, without the tests' pipes."""
    prefix = Path(tempfile.mkdtemp(prefix="lpvfmu-wine-", dir=work_dir))
    server, env = tools.wineserver(), dict(os.environ, WINEPREFIX=str(prefix), WINEDEBUG="-all")
    quiet = {"stdin": subprocess.DEVNULL, "stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    if server and tools.wine():
        subprocess.run([server, "-p"], env=env, timeout=60, **quiet)
        subprocess.run([tools.wine(), "wineboot", "--init"], env=env, timeout=300, **quiet)
    yield prefix
    if server:
        subprocess.run([server, "-k"], env=dict(os.environ, WINEPREFIX=str(prefix)), timeout=60,
                       capture_output=True)
