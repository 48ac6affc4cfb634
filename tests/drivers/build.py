"""Building and running the C test drivers of this folder (fmi_run.c, fmi_fuzz.c).

A driver is compiled for the host with the system C compiler, or for another platform with
zig cc (generator.fmu.platforms.TARGETS), with warnings as errors. `fmu_run_arguments` reads an
FMU's model description and gives fmi_run its fixed call sequence: every Float64 input driven by
its own triangle wave, every Float64 output read.
"""

from __future__ import annotations

import struct
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from generator.fmu.build import fmi_headers_dir
from generator.fmu.platforms import Target, system_compiler, zig_executable

DRIVERS = Path(__file__).resolve().parent
WARNINGS = ("-std=c99", "-O2", "-ffp-contract=off", "-Wall", "-Wextra", "-Werror")
#: (offset, amplitude, period in steps) of the triangle wave of the k-th input: different
#: periods, so every input moves on its own; amplitudes that keep the Duffing loop in range
INPUT_WAVES = ((1.0, 3.0, 200), (0.0, 6.0, 350), (0.3, 0.3, 500), (0.1, 1.0, 170))


def compile_driver(name: str, out_dir: Path, target: Target | None = None, extra_flags=()) -> Path:
    """tests/drivers/<name>.c compiled into out_dir for `target` (None: this machine)."""
    if target is None:
        command, suffix, os_name = system_compiler(), "", "linux" if sys.platform.startswith("linux") else "other"
    else:
        # -s as the FMUs are linked (platforms.py): zig builds its C library once per set of
        # such options, and a second, unstripped MinGW build would cost the first Wine test 2 min
        command = [zig_executable(), "cc", "-target", target.zig_target, "-s"]
        suffix, os_name = (".exe" if target.os == "windows" else ""), target.os
    exe = Path(out_dir) / f"{name}-{target.name if target else 'native'}{suffix}"
    libs = ["-ldl", "-lm"] if os_name == "linux" else ["-lm"]
    subprocess.run(command + list(WARNINGS) + list(extra_flags) + ["-I", str(DRIVERS), "-I", str(fmi_headers_dir()),
                   str(DRIVERS / f"{name}.c"), "-o", exe.name] + libs,
                   check=True, cwd=out_dir, capture_output=True, text=True)
    return exe


@dataclass(frozen=True)
class RunArguments:
    """The FMU-specific arguments of fmi_run: token, inputs, outputs (and their names)."""

    fmi_version: int
    token: str
    inputs: str
    outputs: str
    output_names: tuple[str, ...]

    def argv(self, library: str, steps: int = 1000, h: float = 1e-3) -> list[str]:
        return [str(self.fmi_version), library, self.token, str(steps), repr(h), self.inputs, self.outputs]


def fmu_run_arguments(fmu: Path) -> RunArguments:
    from fmpy import read_model_description
    md = read_model_description(str(fmu))
    real = ("Real", "Float64")
    ins = [v for v in md.modelVariables if v.causality == "input" and v.type in real]
    outs = [v for v in md.modelVariables if v.causality == "output" and v.type in real]
    waves = [INPUT_WAVES[k % len(INPUT_WAVES)] for k in range(len(ins))]
    inputs = ",".join(f"{v.valueReference}:{o!r}:{a!r}:{p}" for v, (o, a, p) in zip(ins, waves)) or "-"
    return RunArguments(int(md.fmiVersion[0]), md.guid if md.fmiVersion == "2.0" else md.instantiationToken,
                        inputs, ",".join(str(v.valueReference) for v in outs), tuple(v.name for v in outs))


def parse_rows(text: str) -> np.ndarray:
    """fmi_run's output: (reads, outputs) doubles, exactly as printed (IEEE bits in hex)."""
    rows = []
    for _k, line in enumerate(text.splitlines()):
        words = line.split()
        if not words:
            continue
        if words[0] == "status":
            raise AssertionError(f"fmi_run: {line}")
        assert int(words[0]) == len(rows), line
        rows.append([struct.unpack(">d", bytes.fromhex(w))[0] for w in words[1:]])
    return np.array(rows)


def input_values(arguments: RunArguments, steps: int = 1000) -> np.ndarray:
    """The inputs fmi_run sets before step k (k = 0 .. steps-1; row 0 also before initialization),
    computed as the C does (the same IEEE operations)."""
    if arguments.inputs == "-":
        return np.zeros((steps, 0))
    cols = []
    for item in arguments.inputs.split(","):
        _, offset, amplitude, period = item.split(":")
        period = int(period)
        col = []
        for k in range(steps):
            x = (k % period) / period
            col.append(float(offset) + float(amplitude) * (4.0 * x - 1.0 if x < 0.5 else 3.0 - 4.0 * x))
        cols.append(col)
    return np.array(cols).T


SANITIZE = ("-fsanitize=address,undefined,float-cast-overflow", "-fno-sanitize-recover=all", "-g", "-O1")
#: ASan/UBSan settings of every fuzz run: stop at the first report, leaks included
SANITIZER_ENV = {"ASAN_OPTIONS": "detect_leaks=1:halt_on_error=1:abort_on_error=0:exitcode=70",
                 "UBSAN_OPTIONS": "halt_on_error=1:print_stacktrace=1:exitcode=71"}


def instrumented_library(fmu: Path, out_dir: Path) -> Path:
    """The FMU's own sources/ compiled with the build's flags plus ASan/UBSan into a shared
    library (the C that is shipped, instrumented)."""
    import zipfile

    from fmpy import read_model_description

    from generator.fmu.build import C_FLAGS
    md = read_model_description(str(fmu))
    ident = md.coSimulation.modelIdentifier
    src = Path(out_dir) / f"{ident}-fmi{md.fmiVersion[0]}-sources"
    with zipfile.ZipFile(fmu) as zf:
        for name in zf.namelist():
            if name.startswith("sources/"):
                zf.extract(name, src)
    files = md.buildConfigurations[0].sourceFileSets[0].sourceFiles
    lib = Path(out_dir) / f"{ident}-fmi{md.fmiVersion[0]}-asan.so"
    subprocess.run(system_compiler() + list(C_FLAGS) + list(SANITIZE) + ["-I", str(src / "sources"),
                   "-I", str(fmi_headers_dir())] + [str(src / "sources" / f) for f in files] + ["-o", str(lib), "-lm"],
                   check=True, capture_output=True, text=True)
    return lib


_TYPE_CODES = {"Real": "r", "Float64": "r", "Integer": "i", "Int32": "i", "Boolean": "b", "String": "s"}
_CAUSALITY_CODES = {"parameter": "p", "input": "i", "output": "o", "independent": "x"}


def fuzz_arguments(fmu: Path) -> tuple[int, str, str]:
    """(FMI version, token, VARIABLES) of fmi_fuzz for the FMU: every variable as vr:TC."""
    from fmpy import read_model_description
    md = read_model_description(str(fmu))
    spec = ",".join(f"{v.valueReference}:{_TYPE_CODES.get(v.type, 'z')}{_CAUSALITY_CODES.get(v.causality, 'l')}"
                    for v in md.modelVariables)
    return int(md.fmiVersion[0]), (md.guid if md.fmiVersion == "2.0" else md.instantiationToken), spec


def range_arguments(fmu: Path) -> tuple[str, ...]:
    """fmi_fuzz's -range VR:LO:HI for every Float64 variable with a documented min and max
    (the plant's solver tolerances): a Set returning OK outside it is a finding."""
    from fmpy import read_model_description
    md = read_model_description(str(fmu))
    out: list[str] = []
    for v in md.modelVariables:
        if v.type in ("Real", "Float64") and v.min is not None and v.max is not None:
            out += ["-range", f"{v.valueReference}:{float(v.min)!r}:{float(v.max)!r}"]
    return tuple(out)


@dataclass(frozen=True)
class FuzzRun:
    """One run of fmi_fuzz: its exit code, the summary counters and what it printed."""

    returncode: int
    summary: dict
    stdout: str
    stderr: str

    @property
    def sanitizer_reports(self) -> int:
        return sum(self.stderr.count(tag) for tag in ("ERROR: AddressSanitizer", "ERROR: LeakSanitizer",
                                                      "runtime error:"))


def run_fuzzer(fuzzer: Path, library: Path, arguments: tuple[int, str, str], seed: int, calls: int,
               *extra: str, timeout: float = 600) -> FuzzRun:
    """fmi_fuzz on `library` with `arguments` = fuzz_arguments(fmu), under SANITIZER_ENV."""
    import os
    version, token, spec = arguments
    run = subprocess.run([str(fuzzer), str(version), str(library), token, str(seed), str(calls), spec, *extra],
                         capture_output=True, text=True, timeout=timeout, env=dict(os.environ, **SANITIZER_ENV))
    last = run.stdout.strip().splitlines()[-1] if run.stdout.strip() else ""
    words = last.split()
    summary = {}
    if words[:1] == ["seed"]:
        summary = {k: (int(v, 16) if k == "checksum" else int(v)) for k, v in zip(words[0::2], words[1::2])}
    return FuzzRun(run.returncode, summary, run.stdout, run.stderr)


_FAULTY_DESCRIPTION = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="{name}" guid="{{faulty-{fault}}}"
    generationTool="tests/drivers/faulty_fmu.c" variableNamingConvention="flat" numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="{name}" canHandleVariableCommunicationStepSize="true"/>
  <ModelVariables>
    <ScalarVariable name="u" valueReference="1" causality="input" variability="continuous"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="y" valueReference="2" causality="output" variability="continuous" initial="calculated"><Real/></ScalarVariable>
  </ModelVariables>
  <ModelStructure><Outputs><Unknown index="2" dependencies=""/></Outputs><InitialUnknowns><Unknown index="2"/></InitialUnknowns></ModelStructure>
</fmiModelDescription>
"""


def faulty_fmu(out_dir: Path, fault: int, name: str = "faulty") -> Path:
    """The FMI 2 FMU of faulty_fmu.c (y = u) built for this machine with FAULT=fault: 0 never
    fails, 1 returns fmi2Error from t = 0.5 s on (with a log message), 2 crashes from 0.5 s on,
    3 kills its process (SIGKILL) at 0.5 s."""
    import zipfile

    from generator.fmu.build import binary_folder

    out_dir = Path(out_dir)
    work = out_dir / f"{name}_build"
    (work / "binaries" / binary_folder(2)).mkdir(parents=True, exist_ok=True)
    lib = work / "binaries" / binary_folder(2) / f"{name}.so"
    subprocess.run(system_compiler() + list(WARNINGS) + ["-fPIC", "-shared", f"-DFAULT={fault}",
                   "-I", str(fmi_headers_dir()), str(DRIVERS / "faulty_fmu.c"), "-o", str(lib)],
                   check=True, capture_output=True, text=True)
    fmu = out_dir / f"{name}.fmu"
    with zipfile.ZipFile(fmu, "w") as zf:
        zf.writestr("modelDescription.xml", _FAULTY_DESCRIPTION.format(name=name, fault=fault))
        zf.write(lib, f"binaries/{binary_folder(2)}/{name}.so")
    return fmu
