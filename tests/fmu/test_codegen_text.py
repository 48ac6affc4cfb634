"""Text from a model file cannot change the meaning of the generated C or XML.

One rule per output language (codegen.c_comment, c_string, xml_text, xml_comment) and
prefixed C names: a hostile description or model path compiles into the same code (compared
after the preprocessor removed the comments) and the same behaviour, with no injected symbol;
the modelDescription parses back to exactly the text given; model names that are C macros or
the core's own names compile; names of generated FMU variables are refused; numbers C cannot
hold as integers are printed as doubles.
"""

from __future__ import annotations

import dataclasses
import re
import subprocess
import xml.etree.ElementTree as ET
import zipfile

import fmpy
import numpy as np
import pytest
import sympy as sp
from fmpy.validation import validate_fmu
from testkit.controllers import hand_controller

from generator.errors import BuildError
from generator.fmu.build import build_plant_fmu
from generator.fmu.codegen import _environments
from generator.fmu.controller_sources import generate_controller_sources
from generator.fmu.plant_sources import generate_plant_sources
from generator.fmu.text import c_checked, c_comment, c_expression, c_string, xml_comment, xml_text
from generator.model import Plant
from generator.synthesis.realization import realize

HOSTILE = ('spring */ __attribute__((constructor)) static void lpvfmu_injected(void) { abort(); } /* damper\n'
           '#error injected\n*\\\n/ int lpvfmu_spliced; ??/\n"; <x a="1"/> &amp; -- ]]> \u202e\u2028 tab\there\r'
           ' end \\')
HOSTILE_PATH = "/tmp/a*/b\\\n*/ int lpvfmu_from_path; /*/x.toml"


def _no_comments(c_source: str, tmp_path) -> str:
    """The C text after the preprocessor removed the comments (nothing else)."""
    path = tmp_path / "source.c"
    path.write_text(c_source)
    out = subprocess.run(["cc", "-fpreprocessed", "-dD", "-E", "-P", str(path)], capture_output=True, text=True,
                         check=True).stdout
    return re.sub(r'"\{[0-9a-f-]+\}"', '"{token}"', out)       # the token hashes the commented source


# ---- the rules themselves --------------------------------------------------------------------

def test_c_comment_rule_leaves_nothing_that_ends_opens_or_splices_a_comment():
    text = c_comment(HOSTILE + HOSTILE_PATH)
    assert "*/" not in text and "/*" not in text and "??" not in text and "\\" not in text
    assert "\n" not in text and "\r" not in text and "\u202e" not in text and "\u2028" not in text
    assert c_comment("Koelewijn, Tóth: rho in [0, 2]") == "Koelewijn, Tóth: rho in [0, 2]"    # plain text kept
    assert c_comment("*/*/") == "* / * /"


def test_c_string_rule_keeps_the_bytes():
    literal = c_string(HOSTILE)
    assert "*/" not in literal and "/*" not in literal and "\n" not in literal and "??" not in literal
    # what C reads back: undo the escapes
    body = literal[1:-1]
    decoded = re.sub(rb"\\([0-7]{3})", lambda m: bytes([int(m.group(1), 8)]),
                     re.sub(r'\\(["\\?])', r"\1", body).encode("latin-1"))
    assert decoded.decode("utf-8") == HOSTILE


def test_xml_rule_escapes_markup_and_refuses_control_characters():
    text = "a < b & \"c\" 'd' > e\tf\ng\rh"
    assert ET.fromstring(f'<e a="{xml_text(text)}">{xml_text(text)}</e>').attrib["a"] == text
    assert ET.fromstring(f'<e a="{xml_text(text)}">{xml_text(text)}</e>').text == text
    for bad in ("\x00", "\x01", "\x1b", "\x7f", "\x85", "\ufffe"):
        with pytest.raises(BuildError, match="control character"):
            xml_text(f"spring{bad}damper")
    assert "--" not in xml_comment("a -- b ---") and not xml_comment("x-").endswith("-")


def test_c_templates_refuse_text_that_bypassed_its_rule():
    """The environment's check: an interpolation holding a comment delimiter, a line splice or
    a control character is an error, so a template that forgets c_comment cannot be rendered."""
    env = _environments()["c"]
    for raw in ("a */ b", "a /* b", "a ??/", "a\\\nb", "a\x01b", "a\u202eb"):
        with pytest.raises(BuildError, match="without its escaping rule"):
            env.from_string("/* {{ text }} */").render(text=raw)
    assert env.from_string("/* {{ text | c_comment }} */").render(text="a */ b") == "/* a * / b */"
    assert c_checked("(v_x1*v_x1)") == "(v_x1*v_x1)"


# ---- a hostile description and model path --------------------------------------------------------

@pytest.mark.needs_cc
def _token(model_description: bytes) -> bytes:
    """FMI 2 guid / FMI 3 instantiationToken."""
    attrib = ET.fromstring(model_description).attrib
    return (attrib.get("guid") or attrib["instantiationToken"]).encode()


@pytest.mark.parametrize("fmi_version", [2, 3])
def test_hostile_description_and_path_change_nothing_in_c_or_xml(fmi_version, tmp_path, duffing, built_fmu):
    hostile = dataclasses.replace(duffing, description=HOSTILE)
    plain = generate_plant_sources(duffing, fmi_version, model_source="models/duffing.toml")
    src = generate_plant_sources(hostile, fmi_version, model_source=HOSTILE_PATH)
    for name in ("sources/model.c", "sources/model.h"):
        assert _no_comments(src.files[name], tmp_path) == _no_comments(plain.files[name], tmp_path), name
    root = ET.fromstring(src.files["modelDescription.xml"].encode())
    assert root.attrib["description"] == f"duffing plant: {HOSTILE}"
    assert [v.attrib["name"] for v in root.iter() if v.tag in ("ScalarVariable", "Float64")] == \
        [v.attrib["name"] for v in ET.fromstring(plain.files["modelDescription.xml"].encode()).iter()
         if v.tag in ("ScalarVariable", "Float64")]

    path = build_plant_fmu(hostile, tmp_path / "hostile.fmu", fmi_version=fmi_version, model_source=HOSTILE_PATH)
    assert validate_fmu(str(path)) == []
    plain_path = build_plant_fmu(duffing, tmp_path / "plain.fmu", fmi_version=fmi_version,
                                 model_source="models/duffing.toml")
    with zipfile.ZipFile(path) as zf, zipfile.ZipFile(plain_path) as zp:
        binary = next(n for n in zf.namelist() if n.startswith("binaries/"))
        # the text lives in comments only: the machine code is the same instruction for instruction
        # (the data differ by the GUID, a hash of the model description, and so the build id)
        (tmp_path / "plain.so").write_bytes(zp.read(binary))
        (tmp_path / "plant.so").write_bytes(zf.read(binary))
    code = [subprocess.run(["objdump", "-d", "-j", ".text", str(tmp_path / so)], capture_output=True, text=True,
                           check=True).stdout.split(":", 2)[-1] for so in ("plant.so", "plain.so")]
    assert code[0] == code[1] and len(code[0]) > 1000
    symbols = subprocess.run(["nm", "-D", "--defined-only", str(tmp_path / "plant.so")], capture_output=True,
                             text=True, check=True).stdout
    assert "lpvfmu_" not in symbols and "fmi" in symbols
    assert fmpy.read_model_description(str(path)).description == f"duffing plant: {HOSTILE}"
    a = fmpy.simulate_fmu(str(path), stop_time=1.0, start_values={"x1_start": 0.4})
    b = fmpy.simulate_fmu(str(built_fmu("plant", fmi_version)), stop_time=1.0, start_values={"x1_start": 0.4})
    assert all(np.array_equal(a[n], b[n]) for n in b.dtype.names)


def test_control_characters_in_a_description_are_refused_before_anything_is_written(tmp_path, duffing):
    with pytest.raises(BuildError, match="U\\+0007"):
        build_plant_fmu(dataclasses.replace(duffing, description="bell\x07"), tmp_path / "p.fmu")
    assert list(tmp_path.iterdir()) == []


def test_hostile_units_and_variable_descriptions_stay_xml_text(duffing):
    plant = duffing
    states = (dataclasses.replace(plant.states[0], unit='m"/><Unit name="evil', description="</ScalarVariable> & <"),
              plant.states[1])
    src = generate_plant_sources(dataclasses.replace(plant, states=states), 2)
    root = ET.fromstring(src.files["modelDescription.xml"].encode())
    units = [u.attrib["name"] for u in root.iter("Unit")]
    assert 'm"/><Unit name="evil' in units and "evil" not in units
    x1 = next(v for v in root.iter("ScalarVariable") if v.attrib["name"] == "x1")
    assert x1.attrib["description"] == "</ScalarVariable> & <"


# ---- model names ----------------------------------------------------------------------------------

def renamed_duffing(mapping: dict[str, str], duffing, **extra_parameters) -> Plant:
    """The Duffing plant with its names replaced (bypassing the model file's check: the
    generator must be safe on its own)."""
    p = duffing
    sub = {Plant.symbol(a): Plant.symbol(b) for a, b in mapping.items()}

    def name(n):
        return mapping.get(n, n)

    return dataclasses.replace(
        p, parameters={**{name(k): v for k, v in p.parameters.items()}, **extra_parameters},
        states=tuple(dataclasses.replace(s, name=name(s.name)) for s in p.states),
        inputs=tuple(dataclasses.replace(u, name=name(u.name)) for u in p.inputs),
        disturbances=tuple(dataclasses.replace(d, name=name(d.name), adds_to=name(d.adds_to)) for d in p.disturbances),
        derivatives=tuple(sp.sympify(e).xreplace(sub) for e in p.derivatives),
        outputs=tuple(dataclasses.replace(o, name=name(o.name), expression=o.expression.xreplace(sub))
                      for o in p.outputs))


#: C macros (<stdio.h>, <math.h>, the include guard of model.h, the core's own), names of the
#: plant core's functions, types and locals, a name gcc predefines in GNU mode
MACRO_NAMES = {"m": "EOF", "k1": "FP_NAN", "k2": "LPVFMU_MODEL_H", "d": "N_STATES", "x1": "linux",
               "x2": "ModelData", "u": "derivatives", "d_in": "x_", "y": "vr_time"}


@pytest.mark.needs_cc
@pytest.mark.parametrize("fmi_version", [2, 3])
def test_model_names_that_are_c_macros_or_core_names_compile_and_behave(fmi_version, tmp_path, built_fmu, duffing):
    plant = renamed_duffing(MACRO_NAMES, duffing)
    path = build_plant_fmu(plant, tmp_path / "macros.fmu", fmi_version=fmi_version)
    assert validate_fmu(str(path)) == []
    t = np.array([0.0, 0.5, 0.5, 1.0])
    rows = list(zip(t, [1.0, 1.0, -3.0, -3.0], [0.0, 0.0, 6.0, 6.0]))
    sig = np.array(rows, dtype=[("time", float), ("u", float), ("d_in", float)])
    renamed_sig = np.array(rows, dtype=[("time", float), ("derivatives", float), ("x_", float)])
    a = fmpy.simulate_fmu(str(path), stop_time=1.0, input=renamed_sig, output=["vr_time", "linux", "ModelData"],
                          start_values={"linux_start": 0.3, "FP_NAN": 0.7})
    b = fmpy.simulate_fmu(str(built_fmu("plant", fmi_version)), stop_time=1.0, input=sig, output=["y", "x1", "x2"],
                          start_values={"x1_start": 0.3, "k1": 0.7})
    # the same equations; sympy orders the terms by name, so the sums round differently
    for new, old in (("vr_time", "y"), ("linux", "x1"), ("ModelData", "x2")):
        assert np.max(np.abs(a[new] - b[old])) <= 1e-12, new
    assert np.max(np.abs(b["y"])) > 0.1


@pytest.mark.parametrize("name, what", [("x1_start", "start value parameter of state x1"),
                                        ("solver_rtol", "solver tolerance"), ("time", "independent variable")])
def test_model_names_of_generated_plant_variables_are_refused(name, what, duffing):
    with pytest.raises(BuildError, match=f"model name '{name}' is also the FMU's {what}"):
        generate_plant_sources(renamed_duffing({"k1": name}, duffing), 2)


@pytest.mark.parametrize("scheduling, measured", [("rho_clipped", "y"), ("xk0_2", "y"), ("rho", "r"), ("time", "y")])
def test_model_names_of_generated_controller_variables_are_refused(scheduling, measured, duffing):
    inc, _ = hand_controller("l2", [[-1.0, 0.0], [0.0, -2.0]], np.zeros((2, 2)), [[1.0], [0.0]], [[1.0, 0.5]],
                             [[0.0, 0.0]], [[0.1]], seed=None)
    y = sp.Symbol(measured, real=True)
    inc = dataclasses.replace(inc, scheduling_names=(scheduling,), input_names=(measured,), scheduling_maps=(y ** 2,))
    with pytest.raises(BuildError, match="is also the FMU's"):
        generate_controller_sources(realize(inc), duffing, 2)


def test_a_name_that_is_no_c_identifier_is_refused_not_mangled(duffing):
    with pytest.raises(BuildError, match="'x 1' is not a C identifier"):
        generate_plant_sources(renamed_duffing({"x1": "x 1"}, duffing), 2)


# ---- numbers ------------------------------------------------------------------------------------

@pytest.mark.needs_cc
def test_integers_beyond_int_are_printed_as_doubles(tmp_path):
    y = sp.Symbol("y", real=True)
    cases = {2 ** 63: 2.0 ** 63, 2 ** 64 + 1: 2.0 ** 64, 10 ** 30: 1e30, -(2 ** 70): -(2.0 ** 70)}
    lines = []
    for i, n in enumerate(cases):
        text = c_expression(sp.Integer(n) * y, {"y": "v_y"}, "t")
        assert str(abs(n)) not in text, text
        lines.append(f"double f{i}(double v_y) {{ return {text}; }}")
    lines.append(f"double g(double v_y) {{ return {c_expression(y / sp.Integer(10 ** 19), {'y': 'v_y'}, 't')}; }}")
    lines.append("int main(void) { printf(\"%.17g %.17g %.17g %.17g %.17g\\n\", f0(1.0), f1(1.0), f2(1.0), f3(1.0),"
                 " g(1.0)); return 0; }")
    (tmp_path / "n.c").write_text("#include <stdio.h>\n#include <math.h>\n" + "\n".join(lines) + "\n")
    subprocess.run(["cc", "-std=c99", "-Wall", "-Wextra", "-Werror", str(tmp_path / "n.c"), "-o", str(tmp_path / "n"),
                    "-lm"], check=True)
    out = [float(v) for v in subprocess.run([str(tmp_path / "n")], capture_output=True, text=True,
                                            check=True).stdout.split()]
    assert out == list(cases.values()) + [1e-19]
    with pytest.raises(BuildError, match="exceeds the double range"):
        c_expression(sp.Integer(10 ** 400) * y, {"y": "v_y"}, "t")
    with pytest.raises(BuildError):
        c_expression(sp.zoo * y, {"y": "v_y"}, "t")
