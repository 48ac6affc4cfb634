"""FMUs that refuse garbage (FMI 2 and FMI 3, through fmpy's low-level API and ctypes).

Every value handed out is finite or the call fails with a log line; a corrupted serialized
FMU state is refused and changes nothing; doStep refuses a communication point that is not the
FMU's time; the plant's step control does not depend on the absolute time; outputs in
initialization mode follow the start values; FMU states still allocated at FreeInstance are
freed; a pointer that is no FMU state of the instance is refused without being dereferenced.
"""

from __future__ import annotations

import ctypes
import shutil
import struct

import numpy as np
import pytest
import sympy as sp
from fmpy.fmi1 import FMICallException
from testkit.fmi_driver import Driver

VERSIONS = [2, 3]


def _raises(call, *args):
    with pytest.raises(FMICallException):
        call(*args)


# ---- outputs ---------------------------------------------------------------------------------

@pytest.mark.parametrize("fmi_version", VERSIONS)
@pytest.mark.parametrize("design", ["l2", "li2"])
def test_a_controller_started_at_1e308_never_returns_inf_with_ok(design, fmi_version, built_fmu, controller_of):
    """Every value returned with status OK is finite; the first overflow (u itself for l2, whose
    C mixes the states; the state at the first doStep for li2, whose u is one state) is an
    error with a log line, and the instance stays in the error state (no further step; reading
    values for diagnosis stays allowed)."""
    realized = controller_of(design)
    drv = Driver(built_fmu(design, fmi_version))
    returned, failed = [], None
    try:
        drv.set(r=1.0, y=0.5, **{f"xk0_{i + 1}": 1e308 for i in range(realized.n_states)})
        calls = [drv.fmu.enterInitializationMode if fmi_version == 2 else
                 lambda: drv.fmu.enterInitializationMode(startTime=0.0),
                 lambda: returned.extend(drv.get("u")), drv.fmu.exitInitializationMode]
        steps = [lambda k=k: drv.step(k * 1e-3, 1e-3) for k in range(20)]
        calls += [call for step in steps for call in (lambda: returned.extend(drv.get("u")), step)]
        for i, call in enumerate(calls):
            try:
                call()
            except FMICallException:
                if failed is None:
                    failed = i
                continue
            assert failed is None or call not in steps, f"a step returned OK after the error at call {failed}"
        assert all(np.isfinite(returned)), returned
        assert failed is not None and failed <= (1 if design == "l2" else 4)
        assert any("non-finite" in m[2] or "not finite" in m[2] for m in drv.errors()), drv.errors()
    finally:
        drv.close()


@pytest.mark.parametrize("fmi_version", VERSIONS)
def test_an_overflowing_output_is_an_error_not_inf(fmi_version, built_fmu):
    drv = Driver(built_fmu("gain", fmi_version)).initialize(k=1e308)
    try:
        drv.set(u=1.0)
        assert drv.get("y") == [1e308]
        drv.set(u=10.0)
        _raises(drv.get, "y")
        assert any("y = inf is not finite" in m[2] for m in drv.errors())
        _raises(drv.step, 0.0, 1e-3)
    finally:
        drv.close()


# ---- serialized FMU states -------------------------------------------------------------------

def _replace_double(blob: bytes, old: float, new: float) -> bytes:
    pattern = struct.pack("d", old)
    assert blob.count(pattern) >= 1, old
    return blob.replace(pattern, struct.pack("d", new))


@pytest.mark.parametrize("fmi_version", VERSIONS)
def test_corrupted_serialized_states_are_refused_and_change_nothing(fmi_version, built_fmu):
    drv = Driver(built_fmu("plant", fmi_version)).initialize(x1_start=0.123456789)
    try:
        for k in range(3):
            drv.step(k * 1e-3, 1e-3)
        state = drv.get_state()
        blob = drv.serialize(state)
        y = drv.get("y", "x2")
        corrupt = {
            "NaN in the data": _replace_double(blob, 0.123456789, float("nan")),      # x1_start
            "negative tolerance": _replace_double(blob, 1e-12, -1e-12),              # solver_rtol
            "infinite time": _replace_double(blob, 2e-3 + 1e-3, float("inf")),
            "truncated": blob[:-8],
            "extended": blob + b"\0" * 8,
            "another FMU's token": blob.replace(b"{", b"(", 1),
            "unknown instance state": blob[:8] + struct.pack("i", 1 << 9) + blob[12:],
            "model-exchange state in co-simulation": blob[:8] + struct.pack("i", 1 << 6) + blob[12:],
        }
        for what, data in corrupt.items():
            n_errors = len(drv.errors())
            with pytest.raises(FMICallException):
                drv.deserialize(data)
            assert len(drv.errors()) > n_errors, what
        assert drv.get("y", "x2") == y                         # nothing changed
        restored = drv.deserialize(blob)                         # the intact one still works
        drv.set_state(restored)
        drv.step(3e-3, 1e-3)
        drv.free_state(restored)
        drv.free_state(state)
    finally:
        drv.close()


@pytest.mark.parametrize("fmi_version", VERSIONS)
def test_corrupted_controller_state_is_refused(fmi_version, built_fmu):
    drv = Driver(built_fmu("li2", fmi_version)).initialize()
    try:
        drv.set(r=0.5, y=0.987654321)
        drv.step(0.0, 1e-3)
        state = drv.get_state()
        blob = drv.serialize(state)
        with pytest.raises(FMICallException):
            drv.deserialize(_replace_double(blob, 0.987654321, float("-inf")))
        assert any("controller data" in m[2] for m in drv.errors())
        drv.free_state(state)
    finally:
        drv.close()


@pytest.mark.parametrize("fmi_version", VERSIONS)
def test_a_pointer_that_is_no_fmu_state_of_the_instance_is_refused(fmi_version, built_fmu):
    a, b = Driver(built_fmu("plant", fmi_version), "a").initialize(), Driver(built_fmu("plant", fmi_version), "b")
    try:
        state = a.get_state()
        b.initialize()
        _raises(b.set_state, state)                           # another instance's state
        _raises(a.set_state, ctypes.c_void_p(0x1000))           # garbage: never dereferenced
        assert any("not an FMU state of this instance" in m[2] for m in b.errors())
        a.set_state(state)
        a.free_state(state)
    finally:
        a.close()
        b.close()


# ---- FMU states left at FreeInstance -------------------------------------------------------------

class _Mallinfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in
                ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks",
                 "keepcost")]


def _heap_in_use() -> int:
    libc = ctypes.CDLL(None)
    libc.mallinfo2.restype = _Mallinfo2
    info = libc.mallinfo2()
    return info.uordblks + info.hblkhd


@pytest.mark.skipif(not hasattr(ctypes.CDLL(None), "mallinfo2"), reason="needs glibc >= 2.33 (mallinfo2)")
@pytest.mark.parametrize("fmi_version", VERSIONS)
def test_fmu_states_still_allocated_at_free_instance_are_freed(fmi_version, built_fmu):
    drv = Driver(built_fmu("li2", fmi_version)).initialize()
    states = []
    before = _heap_in_use()
    for _ in range(2000):
        states.append(drv.get_state())
    allocated = _heap_in_use() - before
    drv.fmu.freeInstance()
    left = _heap_in_use() - before
    shutil.rmtree(drv.unzipdir, ignore_errors=True)
    assert allocated > 2000 * 500                 # the controller's data is ~0.8 kB per state
    assert left < 0.02 * allocated, (allocated, left)


# ---- doStep's communication point -----------------------------------------------------------------

@pytest.mark.parametrize("fmi_version", VERSIONS)
@pytest.mark.parametrize("kind", ["plant", "li2"])
def test_do_step_refuses_a_communication_point_that_is_not_the_fmu_time(kind, fmi_version, built_fmu):
    drv = Driver(built_fmu(kind, fmi_version)).initialize()
    try:
        drv.step(0.0, 1e-3)
        for t in (0.0, 0.5, -1.0, 1.8e308, float("nan"), 1e-3 * (1 + 1e-9)):
            n_errors = len(drv.errors())
            _raises(drv.step, t, 1e-3)
            assert "is not the FMU's time" in drv.errors()[n_errors][2], t
        drv.step(1e-3 * (1 + 1e-15), 1e-3)          # rounding of t0 + k h: accepted
        for k in range(2, 200):                      # and the instance goes on
            drv.step(k * 1e-3, 1e-3)
    finally:
        drv.close()


# ---- the plant at a large absolute time -----------------------------------------------------------

@pytest.mark.parametrize("fmi_version", VERSIONS)
@pytest.mark.parametrize("t0", [1e9, 1e11])
def test_plant_steps_the_same_at_any_start_time(t0, fmi_version, built_fmu):
    """The step control works on the time within the step: from t0 = 1e9 s (the Unix epoch)
    the outputs equal those from t0 = 0 bit for bit (the old minimum step 1e-14 (|t| + h)
    failed after 135 steps at 1e9 s, at once at 1e11 s)."""
    runs = []
    for start in (0.0, t0):
        drv = Driver(built_fmu("plant", fmi_version)).initialize(start_time=start, x1_start=0.2)
        try:
            out = []
            for k in range(1000):
                drv.set(u=5.0 * np.sin(k / 50.0), d_in=1.0)
                drv.step(start + k * 1e-3, 1e-3)
                out.append(drv.get("y", "x2"))
            runs.append(np.array(out))
        finally:
            drv.close()
    assert np.array_equal(runs[0], runs[1])
    assert np.max(np.abs(runs[0][:, 0])) > 0.2


# ---- initialization mode --------------------------------------------------------------------------

@pytest.mark.parametrize("fmi_version", VERSIONS)
def test_outputs_in_initialization_mode_follow_the_start_values(fmi_version, duffing, built_fmu, controller_of):
    plant = duffing
    drv = Driver(built_fmu("plant", fmi_version))
    try:
        drv.set(x1_start=0.3, x2_start=-0.2, u=1.5, k2=4.0)
        drv.fmu.enterInitializationMode() if fmi_version == 2 else drv.fmu.enterInitializationMode(startTime=0.0)
        assert drv.get("y", "x1", "x2") == [0.3, 0.3, -0.2]
        params = dict(plant.parameters, k2=4.0)
        f = sp.lambdify([sp.Symbol(n, real=True) for n in ["x1", "x2", "u", *params]], list(plant.derivatives), "math")
        assert drv.get("der(x1)", "der(x2)") == pytest.approx(f(0.3, -0.2, 1.5, *params.values()), rel=1e-15)
    finally:
        drv.close()
    realized = controller_of("li2")
    drv = Driver(built_fmu("li2", fmi_version))
    try:
        drv.set(xk0_1=0.5, xk0_3=-0.25, r=0.4, y=0.9)
        drv.fmu.enterInitializationMode() if fmi_version == 2 else drv.fmu.enterInitializationMode(startTime=0.0)
        _, _, C, D = realized.state_space(0.81)
        x0 = np.zeros(realized.n_states)
        x0[0], x0[2] = 0.5, -0.25
        assert drv.get("u")[0] == pytest.approx((C @ x0 + D @ np.array([0.4 - 0.9]))[0], rel=1e-12)
    finally:
        drv.close()
