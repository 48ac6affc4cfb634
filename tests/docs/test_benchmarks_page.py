"""bench/run_all.py: the benchmarks page is generated from the bench scripts' own output, with the
machine and the date at the top and one summary row per bench."""

import importlib.util
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _run_all():
    spec = importlib.util.spec_from_file_location("run_all", ROOT / "bench" / "run_all.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_bench_script_is_registered():
    run_all = _run_all()
    scripts = {b.script for b in run_all.BENCHES}
    on_disk = {p.name for p in (ROOT / "bench").glob("*.py")} - {"run_all.py"}
    assert on_disk - scripts <= {"bench_sampled_norm.py"}, on_disk - scripts   # needs its folders
    assert scripts <= on_disk


def test_unknown_bench_is_refused(capsys):
    with pytest.raises(SystemExit) as stop:
        _run_all().main(["--only", "nosuchbench"])
    assert stop.value.code == 2
    assert "no bench named nosuchbench" in capsys.readouterr().err


@pytest.mark.slow
def test_a_quick_run_writes_the_page(tmp_path):
    out = tmp_path / "benchmarks.md"
    assert _run_all().main(["--quick", "--only", "model_loading", "--write", str(out)]) == 0
    text = out.read_text(encoding="utf-8")
    assert text.startswith("# Benchmarks\n")
    assert re.search(r"^- date: \d{4}-\d\d-\d\d \d\d:\d\d UTC", text, re.MULTILINE)
    assert re.search(r"^- machine: .+, \d+ CPUs", text, re.MULTILINE)
    (row,) = [line for line in text.splitlines() if line.startswith("| [model_loading]")]
    assert row.endswith("| ok |")
    # the bench's own printed table is on the page: a line per case count with its time
    assert re.search(r"^\s+250\s+\d+\.\d+\s+\d+\.\d+$", text, re.MULTILINE)
