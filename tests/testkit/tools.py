"""Where the external tools the tests need are, if anywhere (one definition; the `needs_*`
markers of tests/conftest.py skip with the reason when one is absent)."""

from __future__ import annotations

import functools
import os
import shlex
import shutil
from pathlib import Path


def which(*names: str) -> str | None:
    """The first of `names` on PATH."""
    return next((shutil.which(n) for n in names if shutil.which(n)), None)


@functools.cache
def cc() -> str | None:
    """The C compiler the build uses ($CC, else cc), if it is on PATH."""
    command = shlex.split(os.environ.get("CC", "").strip() or "cc")
    return shutil.which(command[0])


@functools.cache
def cmake() -> str | None:
    return shutil.which("cmake")


@functools.cache
def wine() -> str | None:
    return which("wine64", "wine") or next((p for p in ("/usr/lib/wine/wine64",) if os.access(p, os.X_OK)), None)


@functools.cache
def wineserver() -> str | None:
    return which("wineserver") or next((p for p in ("/usr/lib/wine/wineserver64", "/usr/lib/wine/wineserver")
                                        if os.access(p, os.X_OK)), None)


_QEMU_SYSROOTS = ("/usr/aarch64-linux-gnu", "/usr/lib/aarch64-linux-gnu/..")


@functools.cache
def qemu_aarch64() -> str | None:
    return which("qemu-aarch64", "qemu-aarch64-static")


@functools.cache
def aarch64_sysroot() -> str | None:
    return next((r for r in _QEMU_SYSROOTS if Path(r, "lib", "ld-linux-aarch64.so.1").exists()), None)


#: marker -> (is the tool there?, why the test is skipped when not)
NEEDS = {
    "needs_cc": (lambda: cc() is not None, "needs a C compiler (cc, or $CC)"),
    "needs_cmake": (lambda: cmake() is not None, "needs cmake (fmpy compile; apt-get install cmake)"),
    "needs_wine": (lambda: wine() is not None, "needs Wine (apt-get install wine64)"),
    "needs_qemu": (lambda: qemu_aarch64() is not None and aarch64_sysroot() is not None,
                   "needs qemu-user (qemu-aarch64) and an aarch64 glibc (libc6-arm64-cross)"),
}
