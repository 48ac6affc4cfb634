"""`lpvfmu simulate` follows the controller's model: with no signal option it runs the
experiment that model declares (every case, or --case; each into OUT/<case>/), what is not
given comes from that case; `--reference OUTPUT=SIGNAL` per measured output; a repeated one is
refused naming both."""

from __future__ import annotations

import json
import warnings

import pytest
from testkit import DATA

from generator.cli import main


def _built(tmp_path_factory, plant, name):
    from generator.synthesis.design import design_controller
    from generator.workflow import build_fmus
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        designed = {"li2": design_controller(plant, "li2", check=False)}
    return build_fmus(plant, designed, tmp_path_factory.mktemp(name))


@pytest.fixture(scope="module")
def disk_set(tmp_path_factory):
    """The disk of tests/data (not the Duffing): its li2 FMUs and JSON."""
    from generator.model import load_model
    return _built(tmp_path_factory, load_model(DATA / "unbalanced_disk.toml"), "disk")


@pytest.fixture(scope="module")
def coupled_set(tmp_path_factory, designs):
    """examples/coupled_duffing.toml (two outputs y1, y2), li2."""
    return _built(tmp_path_factory, designs.plant("coupled_duffing"), "coupled")


def _sim(built, out, *extra):
    return ["simulate", "--plant", str(built.plant_fmu), "--controller",
            str(built.controller_fmus["li2"]), "--no-progress", "--out", str(out), *extra]


def _report(path):
    return json.loads((path / "report.json").read_text())


def test_without_signals_it_runs_the_models_experiment(disk_set, tmp_path, capsys):
    assert main(_sim(disk_set, tmp_path / "run")) == 0
    report = _report(tmp_path / "run" / "d0")        # the disk's only case, not the Duffing's
    assert report["reference_signal"] == "step:0:2.5:1" and report["case"] == "d0"
    assert report["stop_time"] == 8.0 and report["final_time"] == pytest.approx(8.0)
    assert "case d0: reference step:0:2.5:1" in capsys.readouterr().out


def test_a_given_horizon_keeps_the_models_signals(disk_set, tmp_path):
    assert main(_sim(disk_set, tmp_path / "run", "--stop-time", "2", "--case", "d0")) == 0
    report = _report(tmp_path / "run" / "d0")
    assert report["reference_signal"] == "step:0:2.5:1" and report["stop_time"] == 2.0


def test_an_unknown_case_is_refused(disk_set, tmp_path, capsys):
    assert main(_sim(disk_set, tmp_path / "run", "--case", "d9")) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--case" in err[0] and "d9" in err[0] and "d0" in err[0]
    assert not (tmp_path / "run").exists()


def test_per_output_references_on_two_outputs(coupled_set, tmp_path):
    out = tmp_path / "run"
    assert main(_sim(coupled_set, out, "--reference", "y1=step:0:0.5:1", "--reference",
                     "y2=step:0:-0.1:2", "--stop-time", "3")) == 0
    report = _report(out)
    assert report["reference_signal"] == ["step:0:0.5:1", "step:0:-0.1:2"]
    # one output given: the other from the experiment's (first) case
    assert main(_sim(coupled_set, tmp_path / "one", "--reference", "y2=step:0:0.1:1",
                     "--stop-time", "3")) == 0
    assert _report(tmp_path / "one")["reference_signal"] == ["step:0:0.3:2", "step:0:0.1:1"]


@pytest.mark.parametrize("refs, words", [
    (["y1=step:0:0.5:1", "y1=step:0:0.2:1"], ["y1=step:0:0.5:1", "y1=step:0:0.2:1", "two signals"]),
    (["step:0:0.5:1", "step:0:0.2:1"], ["step:0:0.5:1", "step:0:0.2:1", "two signals"]),
    (["step:0:0.5:1", "y2=step:0:0.2:1"], ["step:0:0.5:1", "y2=step:0:0.2:1"]),
])
def test_a_repeated_reference_is_refused_naming_both(refs, words, tmp_path, capsys):
    argv = ["simulate", "--plant", "p.fmu", "--controller", "c.fmu", "--out", str(tmp_path / "o")]
    for r in refs:
        argv += ["--reference", r]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lpvfmu: error: --reference")
    assert all(w in err[0] for w in words), err[0]


def test_an_unknown_output_is_refused(coupled_set, tmp_path, capsys):
    assert main(_sim(coupled_set, tmp_path / "run", "--reference", "y3=step:0:1:1")) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "y3" in err[0] and "y1, y2" in err[0]


def test_a_measured_only_output_takes_no_reference(tmp_path_factory, designs, tmp_path, capsys):
    """examples/reactor.toml: the conversion is measured, not tracked: simulate runs the
    model's experiment and a reference for the untracked output is refused, naming the tracked."""
    built = _built(tmp_path_factory, designs.plant("reactor"), "reactor")
    assert main(_sim(built, tmp_path / "run", "--stop-time", "2")) == 0
    cases = sorted(p.name for p in (tmp_path / "run").iterdir())
    report = _report(tmp_path / "run" / cases[0])
    assert report["complete"] and report["reference_signal"] == "step:1.0499:1.4:2"
    capsys.readouterr()
    plant = designs.plant("reactor")
    untracked = next(o.name for o in plant.outputs if not o.tracked)
    tracked = next(o.name for o in plant.outputs if o.tracked)
    assert main(_sim(built, tmp_path / "bad", "--reference", f"{untracked}=step:0:1:1")) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and untracked in err[0] and tracked in err[0], err
