"""Every fenced ``sh`` block of README.md runs, in order, in one fresh folder, and exits 0 (then
its ``python`` example) — the README is a user's page, so each command in it is one a user can
type.

The checkout is the installed package: a ``lpvfmu`` on PATH runs ``python -m generator`` from this
tree. Two lines are the quick start's install steps and are not re-run here: ``python3 -m venv
.venv && . .venv/bin/activate && pip install .`` (the test already runs inside an environment
with the package; what follows it, ``lpvfmu generate``, is run) and ``pip install ".[test]" &&
python -m pytest -q``, which is the command CI runs (``.ci/run``): that one is checked to be
there, word for word, rather than run inside itself.
"""

import os
import re
import stat
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
TEST_COMMAND = 'pip install ".[test]" && python -m pytest -q'
INSTALL_PREFIX = "python3 -m venv .venv && . .venv/bin/activate && pip install . && "


def sh_blocks(text, language="sh"):
    """The bodies of the fenced blocks whose info string is `language`, in order."""
    return re.findall(rf"^```{language}\n(.*?)^```", text, flags=re.MULTILINE | re.DOTALL)


def runnable(block):
    """The block as the test runs it (None: the block is CI's own test command)."""
    body = block.strip()
    if body == TEST_COMMAND:
        return None
    if body.startswith(INSTALL_PREFIX):
        return body[len(INSTALL_PREFIX):]
    assert "pip install" not in body, f"an install step the test does not know how to run: {body}"
    return body


def test_the_readme_test_command_is_what_ci_runs():
    blocks = [b.strip() for b in sh_blocks(README.read_text(encoding="utf-8"))]
    assert blocks[0] == INSTALL_PREFIX + "lpvfmu generate"
    assert blocks[1] == TEST_COMMAND
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8").splitlines()
    assert TEST_COMMAND in ci, ".ci/run no longer runs the README's test command"


def test_block_extraction():
    text = "x\n```sh\na\nb\n```\n```python\nc\n```\n```sh\nd\n```\n"
    assert sh_blocks(text) == ["a\nb\n", "d\n"]
    assert sh_blocks(text, "python") == ["c\n"]


@pytest.mark.slow
def test_every_readme_command_runs(tmp_path):
    bindir = tmp_path / "bin"
    bindir.mkdir()
    shim = bindir / "lpvfmu"
    shim.write_text(f'#!/bin/sh\nexec "{sys.executable}" -m generator "$@"\n')
    shim.chmod(shim.stat().st_mode | stat.S_IEXEC)
    work = tmp_path / "work"
    work.mkdir()
    env = dict(os.environ, PYTHONPATH=str(ROOT),
               PATH=os.pathsep.join([str(bindir), str(Path(sys.executable).parent), os.environ["PATH"]]))
    blocks = [runnable(b) for b in sh_blocks(README.read_text(encoding="utf-8"))]
    assert len(blocks) >= 4
    for body in filter(None, blocks):
        done = subprocess.run(["bash", "-euo", "pipefail", "-c", body], cwd=work, env=env,
                              capture_output=True, text=True, timeout=900)
        assert done.returncode == 0, f"README block failed ({done.returncode}):\n{body}\n{done.stderr[-3000:]}"
    # the library's example runs too (after the commands: it writes fmus/ again)
    for body in sh_blocks(README.read_text(encoding="utf-8"), "python"):
        done = subprocess.run([sys.executable, "-c", body], cwd=work, env=env, capture_output=True,
                              text=True, timeout=900)
        assert done.returncode == 0, f"README python block failed:\n{body}\n{done.stderr[-3000:]}"
    # what the blocks say they write is there
    for path in ("fmus/report.html", "run_li2_d6/trajectory.csv", "duffing_li2_d6.ssp",
                 "duffing_li2_loop.fmu", "duffing_li2_controller.mat", "duffing_li2", "loop.csv",
                 "camp/summary.json"):
        assert (work / path).exists(), path
