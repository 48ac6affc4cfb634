"""The checks of `lpvfmu report`'s inputs: every file it reads, before the page is built.

Each JSON is checked against a small schema of the fields the page uses (their types; the
numbers it computes with must be finite, the numbers it only prints may be NaN or infinite,
which the page shows as "n/a"); campaign.csv must be UTF-8 with the columns the page reads and
no field over CSV_FIELD_LIMIT characters; every file must be a regular file (a FIFO or a device
is never opened: reading one could block forever). A failure is one ReportError naming the file
and the field; nothing is written then, so the previous page stays.

    >>> check_controller({"format": 1, "design": ["li2"]}, Path("c.json"))  # doctest: +SKIP
    ReportError: c.json: field 'design': expected a string, got a list
"""

from __future__ import annotations

import math
import os
import stat
from pathlib import Path
from typing import Any, Callable, Mapping

from ..errors import ReportError, ReportFieldError

#: the longest campaign.csv field the report reads (the csv module's own default limit)
CSV_FIELD_LIMIT = 131072
#: the largest file the report reads (a controller JSON of a fine grid is a few MB)
MAX_FILE_BYTES = 256 * 1024 ** 2


def _kind(v) -> str:
    return {dict: "an object", list: "a list", str: "a string", bool: "a boolean",
            type(None): "null"}.get(type(v), "a number" if isinstance(v, (int, float))
                                    else type(v).__name__)


# ---- the schema: a spec is a function (value, field) -> None that raises ReportFieldError ----------------

Spec = Callable[[Any, str], None]


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def FINITE(v, field: str) -> None:
    """A finite number (the page computes with it)."""
    if not _is_number(v):
        raise ReportFieldError(field, f"expected a number, got {_kind(v)}")
    if not math.isfinite(v):
        raise ReportFieldError(field, f"not finite ({v})")


def NUMBER(v, field: str) -> None:
    """A number, NaN and infinity allowed (the page only prints it, as "n/a")."""
    if not _is_number(v):
        raise ReportFieldError(field, f"expected a number, got {_kind(v)}")


def STRING(v, field: str) -> None:
    if not isinstance(v, str):
        raise ReportFieldError(field, f"expected a string, got {_kind(v)}")


def BOOLEAN(v, field: str) -> None:
    if not isinstance(v, bool):
        raise ReportFieldError(field, f"expected true or false, got {_kind(v)}")


def SCALAR(v, field: str) -> None:
    """A string, number, boolean or null (printed as it is)."""
    if not (v is None or isinstance(v, (str, bool)) or _is_number(v)):
        raise ReportFieldError(field, f"expected a string, number or boolean, got {_kind(v)}")


def ANY(v, field: str) -> None:
    del v, field


def optional(spec: Spec) -> Spec:
    def check(v, field):
        if v is not None:
            spec(v, field)
    return check


def list_of(spec: Spec) -> Spec:
    def check(v, field):
        if not isinstance(v, list):
            raise ReportFieldError(field, f"expected a list, got {_kind(v)}")
        for i, x in enumerate(v):
            spec(x, f"{field}[{i}]")
    return check


def map_of(spec: Spec) -> Spec:
    def check(v, field):
        if not isinstance(v, dict):
            raise ReportFieldError(field, f"expected an object, got {_kind(v)}")
        for k, x in v.items():
            spec(x, f"{field}.{k}")
    return check


def finite_array(v, field: str) -> None:
    """Nested lists of finite numbers (a matrix of the JSON)."""
    if isinstance(v, list):
        for i, x in enumerate(v):
            finite_array(x, f"{field}[{i}]")
    else:
        FINITE(v, field)


def obj(required: Mapping[str, Spec], optional_fields: Mapping[str, Spec] | None = None) -> Spec:
    """An object with `required` fields and `optional_fields` (absent or null)."""
    def check(v, field):
        if not isinstance(v, dict):
            raise ReportFieldError(field, f"expected an object, got {_kind(v)}")
        prefix = f"{field}." if field else ""
        for name, spec in required.items():
            if name not in v:
                raise ReportFieldError(f"{prefix}{name}", "missing")
            spec(v[name], f"{prefix}{name}")
        for name, spec in (optional_fields or {}).items():
            if v.get(name) is not None:
                spec(v[name], f"{prefix}{name}")
    return check


def _check(data, spec: Spec, path: Path) -> None:
    try:
        spec(data, "")
    except ReportFieldError as bad:
        raise ReportError(f"{path}: field '{bad.field}': {bad.problem}") from None


# ---- the files -------------------------------------------------------------------------------

_CONTROLLER = obj(
    {"format": FINITE, "design": STRING, "model": STRING, "gamma": FINITE,
     "scheduling": obj({"names": list_of(STRING), "lower": list_of(FINITE),
                        "upper": list_of(FINITE)}, {"maps": list_of(STRING)}),
     "samples": list_of(obj({"rho": list_of(FINITE)},
                            {"plant": map_of(finite_array), "controller": map_of(finite_array)})),
     "inputs": list_of(STRING), "outputs": list_of(STRING)},
    {"source": STRING, "preset": STRING, "options": map_of(ANY), "solver": map_of(ANY),
     "realization": obj({}, {"form": STRING}),
     "verification": obj({}, {"checks": list_of(obj({"state": STRING, "check": STRING},
                                                    {"measured": SCALAR})),
                              "points": SCALAR, "passed": BOOLEAN, "fastest_pole": NUMBER,
                              "fastest_pole_rho": list_of(NUMBER)})})


def check_controller(data: dict, path: Path) -> None:
    """A controller JSON: the fields the page reads, then its decision data as the controller
    loader (interop/controller_json.py) reads it (types, shapes, finite numbers)."""
    from ..errors import LpvFmuError
    from ..interop.controller_json import controller_from_json

    _check(data, _CONTROLLER, path)
    if not data["gamma"] > 0:
        raise ReportError(f"{path}: field 'gamma': must be > 0, got {data['gamma']}")
    try:
        controller_from_json(data, source=str(path))
    except LpvFmuError as exc:
        raise ReportError(str(exc)) from None


#: the metrics of a run the page prints
_METRICS = ("overshoot_percent", "settling_time", "max_abs_e_last", "peak_to_peak_e_last",
            "max_rho", "time_rho_outside", "u_min", "u_max", "time_saturated")
_EXPERIMENT = obj(
    {}, {"figures": list_of(STRING), "errors": list_of(STRING), "kind": STRING, "mode": STRING,
         "stop_time": NUMBER, "step_size": NUMBER, "passed": SCALAR, "reference_signal": SCALAR,
         "experiment": obj({}, {"note": STRING}),
         "runs": list_of(obj({}, {
             "design": STRING, "case": SCALAR, "disturbance_N": FINITE, "complete": BOOLEAN,
             "error": STRING, "metrics": obj({}, {k: NUMBER for k in _METRICS}), "checks": map_of(SCALAR),
             "checks_note": STRING, "verdicts": map_of(SCALAR),
             "deviation": map_of(optional(obj({}, {"max_abs_dy": NUMBER})))})),
         "claim": obj({}, {"reproduced": SCALAR, "statement": STRING, "evidence": list_of(ANY),
                           "verdicts": map_of(SCALAR)})})


def check_experiment(data: dict, path: Path) -> None:
    """experiment/summary.json of a generate folder."""
    _check(data, _EXPERIMENT, path)


_KIND = obj({}, {k: NUMBER for k in ("count", "count_rho_in_P", "count_guarantee_applies",
                                     "max_ratio_rho_in_P", "max_ratio_rho_in_P_over_gamma",
                                     "max_ratio_all", "count_rho_in_P_above_gamma")})
_CAMPAIGN = obj(
    {"verdict": obj({}, {"text": STRING, "passed": optional(BOOLEAN),
                         "not_guaranteed": map_of(STRING)}),
     "kinds": map_of(_KIND)},
    {"gamma": FINITE, "design": STRING, "model": STRING, "fmus": map_of(optional(STRING)),
     "figures": list_of(STRING), "files": list_of(STRING),
     "sampled_data_norm": map_of(ANY), "search": map_of(ANY), "worst_case": map_of(ANY),
     "montecarlo": obj({}, {"fractions": map_of(ANY)}), "guarantee": ANY})


def check_campaign(data: dict, path: Path) -> None:
    """A campaign's summary.json."""
    _check(data, _CAMPAIGN, path)


#: the columns of campaign.csv the page reads (page.CAMPAIGN_COLUMNS and the ranking)
CAMPAIGN_CSV_COLUMNS = ("kind", "ratio", "complete")


def check_regular_file(path: Path) -> None:
    """`path` is a regular file (not a FIFO, a device, a socket or a folder) of a size the
    report reads; lstat's view for a link is followed once by stat, never by opening it."""
    try:
        st = os.stat(path)
    except OSError as exc:
        raise ReportError(f"{path}: cannot read ({exc.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        raise ReportError(f"{path}: not a regular file")
    if st.st_size > MAX_FILE_BYTES:
        raise ReportError(f"{path}: {st.st_size} bytes, more than the {MAX_FILE_BYTES} bytes "
                          f"the report reads")


def read_campaign_csv(path: Path) -> list[dict]:
    """campaign.csv's rows as text cells: UTF-8, fields of at most CSV_FIELD_LIMIT
    characters, the columns the page reads present."""
    import csv

    check_regular_file(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as exc:
        raise ReportError(f"{path}: cannot read ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise ReportError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    reader = csv.DictReader(text.splitlines(keepends=True))
    rows = []
    try:
        missing = [c for c in CAMPAIGN_CSV_COLUMNS if c not in (reader.fieldnames or [])]
        if missing:
            raise ReportError(f"{path}: column '{missing[0]}' missing (not a campaign.csv of "
                              f"lpvfmu)")
        for row in reader:
            for k, v in row.items():
                if k is None or v is None:
                    raise ReportError(f"{path}:{reader.line_num}: {len(reader.fieldnames)} "
                                      f"columns expected")
                if len(v) > CSV_FIELD_LIMIT:
                    raise ReportError(f"{path}:{reader.line_num}: field '{k}': {len(v)} "
                                      f"characters, more than the limit {CSV_FIELD_LIMIT}")
            rows.append(row)
    except csv.Error as exc:
        if "field larger than field limit" in str(exc):
            raise ReportError(f"{path}:{reader.line_num + 1}: a field longer than the limit "
                              f"{CSV_FIELD_LIMIT} characters") from None
        raise ReportError(f"{path}:{reader.line_num}: not a CSV file ({exc})") from None
    return rows
