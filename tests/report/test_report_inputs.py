"""`lpvfmu report DIR` on damaged inputs (generator/report/validate.py): each class of damage to
a generate or a campaign folder is one `lpvfmu: error:` line naming the file and the field,
exit 2, no traceback, and the page that was there is kept byte for byte."""

from __future__ import annotations

import csv
import json
import os
import shutil
from pathlib import Path

import pytest

from generator.cli import main

CONTROLLER = "duffing_li2_controller.json"


def _edit_json(path: Path, change) -> None:
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data, allow_nan=True))


@pytest.fixture
def generate_copy(generated, tmp_path) -> Path:
    copy = tmp_path / "gen"
    shutil.copytree(generated, copy)
    return copy


@pytest.fixture
def campaign_copy(generated, tmp_path) -> Path:
    """A campaign folder as `lpvfmu campaign` leaves it, in the fields the report reads: its
    summary.json, its campaign.csv and a page built from them."""
    folder = tmp_path / "camp"
    folder.mkdir()
    summary = {"model": "duffing", "design": "li2", "gamma": 1.5,
               "fmus": {"controller_json": str(generated / CONTROLLER)},
               "kinds": {"gain": {"count": 2, "complete": 2, "count_rho_in_P": 2,
                                  "max_ratio_rho_in_P": 0.5, "max_ratio_all": 0.5,
                                  "max_ratio_rho_in_P_over_gamma": 0.33,
                                  "count_rho_in_P_above_gamma": 0}},
               "verdict": {"text": "respects gamma", "passed": True}}
    (folder / "summary.json").write_text(json.dumps(summary))
    with open(folder / "campaign.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["kind", "pair", "member", "ratio", "rho_in_P", "complete"])
        w.writerow(["gain", 0, "a", 0.5, "true", "true"])
        w.writerow(["gain", 0, "b", 0.4, "true", "true"])
    assert main(["report", str(folder)]) == 0
    return folder


def _refused(capsys, folder: Path, *words) -> str:
    page = (folder / "report.html").read_bytes()
    capsys.readouterr()
    assert main(["report", str(folder)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lpvfmu: error: "), err
    assert "Traceback" not in err[0]
    for w in words:
        assert w in err[0], (w, err[0])
    assert (folder / "report.html").read_bytes() == page         # the old page kept
    return err[0]


def test_gamma_as_a_string(generate_copy, capsys):
    _edit_json(generate_copy / CONTROLLER, lambda d: d.update(gamma="1.2"))
    _refused(capsys, generate_copy, CONTROLLER, "field 'gamma'", "expected a number")


def test_design_as_a_list(generate_copy, capsys):
    _edit_json(generate_copy / CONTROLLER, lambda d: d.update(design=["li2"]))
    _refused(capsys, generate_copy, CONTROLLER, "field 'design'", "expected a string")


def test_nan_in_the_samples(generate_copy, capsys):
    _edit_json(generate_copy / CONTROLLER, lambda d: d["samples"][3]["rho"].__setitem__(0, float("nan")))
    _refused(capsys, generate_copy, CONTROLLER, "field 'samples[3].rho[0]'", "not finite")


def test_experiment_summary_values_of_the_wrong_type(generate_copy, capsys):
    path = generate_copy / "experiment" / "summary.json"
    _edit_json(path, lambda d: d["runs"][0].update(metrics="fast"))
    _refused(capsys, generate_copy, str(path), "field 'runs[0].metrics'", "expected an object")


def test_campaign_csv_not_utf8(campaign_copy, capsys):
    with open(campaign_copy / "campaign.csv", "ab") as fh:
        fh.write(b"gain,1,a,\xff\xfe,true,true\n")
    _refused(capsys, campaign_copy, "campaign.csv", "not UTF-8")


def test_campaign_csv_field_over_the_limit(campaign_copy, capsys):
    with open(campaign_copy / "campaign.csv", "a") as fh:
        fh.write(f"gain,1,a,{'9' * 131073},true,true\n")
    _refused(capsys, campaign_copy, "campaign.csv", "131072")


@pytest.mark.parametrize("field", ["fmus", "kinds"])
def test_campaign_summary_field_as_a_string(campaign_copy, capsys, field):
    _edit_json(campaign_copy / "summary.json", lambda d: d.update({field: "everything"}))
    _refused(capsys, campaign_copy, "summary.json", f"field '{field}'", "expected an object")


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs here")
def test_a_fifo_is_refused_not_opened(generate_copy, capsys):
    os.mkfifo(generate_copy / "zz_li2_controller.json")       # opening it would block forever
    _refused(capsys, generate_copy, "zz_li2_controller.json", "not a regular file")


def test_campaign_csv_without_its_columns(campaign_copy, capsys):
    (campaign_copy / "campaign.csv").write_text("a,b\n1,2\n")
    _refused(capsys, campaign_copy, "campaign.csv", "column 'kind' missing")


def test_a_full_disk_names_the_file_and_folder(generate_copy, capsys, monkeypatch):
    """ENOSPC while the page is written: one line with the page and its folder, the old page
    kept, no temporary file left."""
    import errno

    real = Path.write_text

    def full(self, *a, **k):
        if self.name.startswith(".report.html."):
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(self, *a, **k)
    monkeypatch.setattr(Path, "write_text", full)
    line = _refused(capsys, generate_copy, "report.html", f"'{generate_copy}'",
                    "No space left on device")
    assert "cannot write into" in line
    assert not list(generate_copy.glob(".report.html.*"))


def test_matrices_of_the_wrong_shape(generate_copy, capsys):
    """Values each well-typed and finite that do not fit together: still one line."""
    _edit_json(generate_copy / CONTROLLER,
               lambda d: d["samples"][0]["plant"].update(A=[[1.0, 2.0, 3.0]]))
    _refused(capsys, generate_copy, str(generate_copy))
