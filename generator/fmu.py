"""Stage 9: compile the generated C, package the FMU, validate it, write it atomically.

The binary is compiled directly with the system C compiler (`$CC`, else `cc`) with warnings as
errors; the FMI headers come from the installed fmpy package at build time (never copied into
the repository). The FMU carries its `sources/` so that `fmpy compile` (CMake) rebuilds it.
An FMU is validated with fmpy's validation before it is moved to its final path with
os.replace, so a failed build never leaves a partial file.

    >>> build_plant_fmu(builtin_model(), Path("fmus/duffing_plant.fmu"))   # doctest: +SKIP
"""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import tempfile
import zipfile
from pathlib import Path

from .codegen import (FmuSources, generate_controller_sources, generate_gain_sources,
                      generate_plant_sources)
from .errors import BuildError
from .model import Plant
from .realization import RealizedController

C_FLAGS = ("-std=c99", "-O2", "-fPIC", "-Wall", "-Wextra", "-Werror", "-shared")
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


def compile_binary(sources_dir: Path, source_files, target: Path) -> None:
    """Compile the listed sources into the shared library `target` (the translation units in
    parallel, then one link step)."""
    cc = c_compiler()
    include = ["-I", str(sources_dir), "-I", str(fmi_headers_dir())]
    compile_flags = [f for f in C_FLAGS if f != "-shared"]
    objects, jobs = [], []
    for name in source_files:
        obj = target.parent / (Path(name).stem + ".o")
        objects.append(obj)
        jobs.append((name, cc + compile_flags + include + ["-c", str(sources_dir / name), "-o", str(obj)]))
    link = cc + list(C_FLAGS) + [str(o) for o in objects] + ["-o", str(target), "-lm"]
    try:
        running = [(name, subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
                   for name, cmd in jobs]
        results = [(name, proc.returncode, *proc.communicate(timeout=300)) for name, proc in running]
        results = [(name, proc.returncode, out, err) for (name, proc), (_, _, out, err) in zip(running, results)]
        for name, code, out, err in results:
            if code != 0:
                raise BuildError(f"compiling {name} of {target.stem} failed: {_first_error(err + out)}")
        linked = subprocess.run(link, capture_output=True, text=True, timeout=300)
    except OSError as exc:
        raise BuildError(f"cannot run the C compiler '{cc[0]}': {exc}") from None
    except subprocess.TimeoutExpired:
        raise BuildError(f"compiling {target.stem} timed out") from None
    if linked.returncode != 0:
        raise BuildError(f"linking {target.name} failed: {_first_error(linked.stderr + linked.stdout)}")
    for obj in objects:
        obj.unlink()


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
        compile_binary(root / "sources", sources.source_files, binary)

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
