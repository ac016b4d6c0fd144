import casadi as ca
import numpy as np

from ndp_cli.control import codegen


def _function(scale):
    x = ca.SX.sym("x", 3)
    y = ca.SX.sym("y", 2, 3)
    return ca.Function("ndp_test_fn", [x, y], [ca.sin(x) * scale, y @ x], ["x", "y"], ["s", "yx"])


def _fill(bound):
    bound.inputs["x"][...] = [[0.1, -0.4, 2.0]]
    bound.inputs["y"][...] = np.arange(6.0).reshape(3, 2)  # column-major 2x3: columns are rows here
    assert bound() == 0
    return bound.outputs["s"].copy(), bound.outputs["yx"].copy()


def test_compiled_function_matches_casadi_and_is_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("NDP_CACHE_DIR", str(tmp_path))
    f = _function(2.0)
    bound = codegen.compile_functions([f], "ndp_test")["ndp_test_fn"]
    assert bound.compiled
    s, yx = _fill(bound)
    Y = np.arange(6.0).reshape(3, 2).T
    x = np.array([0.1, -0.4, 2.0])
    np.testing.assert_allclose(s[0], 2.0 * np.sin(x))
    np.testing.assert_allclose(yx[0], Y @ x)
    libs = sorted((tmp_path / "nmpc").glob("ndp_test_*.so"))
    assert len(libs) == 1
    stamp = libs[0].stat().st_mtime_ns
    again = codegen.compile_functions([f], "ndp_test")["ndp_test_fn"]
    assert again.compiled and libs[0].stat().st_mtime_ns == stamp  # loaded, not rebuilt
    other = codegen.compile_functions([_function(3.0)], "ndp_test")["ndp_test_fn"]
    assert len(list((tmp_path / "nmpc").glob("ndp_test_*.so"))) == 2  # other source, other library
    np.testing.assert_allclose(_fill(other)[0][0], 3.0 * np.sin(x))


def test_without_a_compiler_the_virtual_machine_gives_the_same_numbers(tmp_path, monkeypatch):
    monkeypatch.setenv("NDP_CACHE_DIR", str(tmp_path))
    f = _function(2.0)
    compiled = _fill(codegen.compile_functions([f], "ndp_test")["ndp_test_fn"])
    monkeypatch.setattr(codegen, "_compiler", lambda: None)
    vm = codegen.compile_functions([f], "ndp_test")["ndp_test_fn"]
    assert not vm.compiled
    for a, b in zip(_fill(vm), compiled, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-14)


def test_bound_input_reads_the_given_array(tmp_path, monkeypatch):
    monkeypatch.setenv("NDP_CACHE_DIR", str(tmp_path))
    bound = codegen.compile_functions([_function(1.0)], "ndp_test")["ndp_test_fn"]
    shared = np.array([[0.5, 0.0, 0.0]])
    bound.bind_input("x", shared)
    bound()
    np.testing.assert_allclose(bound.outputs["s"][0], np.sin([0.5, 0.0, 0.0]))
    shared[0, 1] = 1.0
    bound()
    np.testing.assert_allclose(bound.outputs["s"][0, 1], np.sin(1.0))


def test_one_model_is_built_once_a_process_and_each_nmpc_owns_its_buffers(vehicle):
    from ndp_cli.control.nmpc import Nmpc, NmpcOptions
    from ndp_cli.control.reference import hover_reference

    opt = NmpcOptions(control_period_s=0.02)
    first, second = Nmpc(vehicle, opt), Nmpc(vehicle, opt)
    assert first._lin.function is second._lin.function  # built once
    assert first._lin.inputs["Xr"] is not second._lin.inputs["Xr"]  # bound twice
    heavier = Nmpc(vehicle.replace(mass_kg=1.2 * vehicle.mass_kg), opt)
    assert heavier._lin.function is not first._lin.function

    ref = hover_reference(vehicle, first.horizon, dt_pred_s=opt.dt_pred_s)
    x0, x1 = ref.states[0].copy(), ref.states[0].copy()
    x0[2] -= 0.2
    x1[0] += 0.3
    alone = Nmpc(vehicle, opt)
    want = [alone.step(x0, ref).u.copy() for _ in range(3)]
    got0, got1 = [], []
    for _ in range(3):  # two instances stepped in turn: neither reads the other's plan
        got0.append(first.step(x0, ref).u.copy())
        got1.append(second.step(x1, ref).u.copy())
    assert [g.tobytes() for g in got0] == [w.tobytes() for w in want]
    assert got1[0].tobytes() != got0[0].tobytes()
