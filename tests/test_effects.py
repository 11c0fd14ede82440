"""Tests of the effect registry (pipeline.model.effects): names, rules, nesting, extension."""

import sys
import textwrap

import numpy as np
import pytest
from numpy.testing import assert_allclose

from pipeline.errors import ConfigError, ModelError
from pipeline.model import effects as fx
from pipeline.model import kernel

CTX = fx.ModelContext(dummy_mass=0.35, plate_mass=15.0, plate_freq_hz=370.0, plate_zeta=0.01,
                      x_max=4e-3, v_max=3.1)
V0 = float(np.sqrt(2 * 9.81 * 0.5))
ST = np.arange(1, 21) * 1e-3


def _samples(spec, x):
    p = spec.kernel_params(np.atleast_2d(x), ctx=CTX, impact_velocity=V0)
    r = kernel.simulate_batch(p, sample_times=ST, return_samples=True, duration=0.021,
                              **spec.flags())
    return r.samples[0]


def test_registry_has_exactly_the_named_effects_in_order():
    assert fx.names()[:7] == ["plate_dynamics", "bilinear_body", "plate_parameters",
                              "sensor_bandwidth", "impact_velocity", "two_body",
                              "tensionless_contact"]
    with pytest.raises(ConfigError, match="did you mean 'two_body'"):
        fx.get("two_bodys")


def test_baselines_and_applicability_rules():
    assert fx.ModelSpec.baseline("rigid").flags()["surface"] == "rigid"
    lin = fx.ModelSpec.baseline("linear")
    assert lin.flags()["surface"] == "plate"
    assert fx.get("plate_dynamics").applicable(lin.effects) == "already in the model"
    assert "needs plate_dynamics" in fx.get("plate_parameters").applicable(())
    assert fx.get("plate_parameters").applicable(lin.effects) is None
    with pytest.raises(ModelError, match="cannot add effect 'plate_parameters'"):
        fx.ModelSpec(("plate_parameters",))
    with pytest.raises(ConfigError, match="unknown baseline"):
        fx.ModelSpec.baseline("soft")


@pytest.mark.parametrize("effect", ["bilinear_body", "plate_parameters", "sensor_bandwidth",
                                    "impact_velocity", "tensionless_contact"])
def test_neutral_values_reproduce_the_model_without_the_effect(effect):
    """Nested effects: at their neutral values the augmented model IS the baseline (the
    warm start of every refit), to round-off."""
    base = fx.ModelSpec.baseline("linear")
    aug = base.plus(effect)
    x0 = [0.6, 70.0, 0.25]
    xn = x0 + [c.neutral for c in aug.coordinates(CTX)[3:]]
    assert_allclose(_samples(aug, xn), _samples(base, x0), rtol=1e-9, atol=1e-9)


def test_plate_dynamics_and_two_body_map_to_the_kernel():
    rigid = fx.ModelSpec.baseline("rigid")
    plate = rigid.plus("plate_dynamics")
    p = plate.kernel_params(np.array([[0.6, 70.0, 0.25]]), ctx=CTX, impact_velocity=V0)
    w = 2 * np.pi * 370.0
    assert_allclose(p["surface_stiffness"], 15.0 * w * w, rtol=1e-12)
    assert_allclose(p["surface_damping"], 2 * 0.01 * 15.0 * w, rtol=1e-12)
    # a tiny, stiff torso barely changes the response (the neutral end of two_body)
    tb = fx.ModelSpec.baseline("linear").plus("two_body")
    near = _samples(tb, [0.6, 70.0, 0.25, 0.02, 40.0, 0.2])
    base = _samples(fx.ModelSpec.baseline("linear"), [0.6, 70.0, 0.25])
    assert np.max(np.abs(near - base)) < 0.1 * np.max(np.abs(base))
    # impact_velocity scales the speed
    iv = fx.ModelSpec.baseline("linear").plus("impact_velocity")
    q = iv.kernel_params(np.array([[0.6, 70.0, 0.25, 0.9]]), ctx=CTX, impact_velocity=V0)
    assert_allclose(q["impact_velocity"], 0.9 * V0, rtol=1e-12)


def test_sensor_and_contact_parameters():
    s = fx.ModelSpec.baseline("linear").plus("sensor_bandwidth")
    p = s.kernel_params(np.array([[0.6, 70.0, 0.25, 2.0], [0.6, 70.0, 0.25, 0.0]]), ctx=CTX,
                        impact_velocity=V0)
    assert_allclose(p["sensor_cutoff_hz"][0], 500.0, rtol=1e-12)
    assert np.isinf(p["sensor_cutoff_hz"][1])
    assert fx.get("sensor_bandwidth").derived({"sensor_period_ms": 4.0}, CTX) == {
        "sensor_cutoff_hz": 250.0}
    # the in-situ plate in session.toml's units: the ratios times the datasheet's
    insitu = fx.get("plate_parameters").derived(
        {"plate_freq_ratio": 0.9, "plate_zeta": 0.05, "plate_mass_ratio": 1.15}, CTX)
    assert_allclose([insitu["plate_natural_frequency_hz"], insitu["plate_top_mass_kg"]],
                    [333.0, 17.25], rtol=1e-12)
    # which bounds are the quantity's own limits (a fit there is a value, not a clip)
    lim = {p.name: p.limits for e in ("tensionless_contact", "two_body", "sensor_bandwidth",
                                      "plate_parameters") for p in fx.get(e).parameters(CTX)}
    assert lim["hc_blend"] == (True, True) and lim["torso_mass_frac"] == (False, True)
    assert lim["sensor_period_ms"] == (True, False) and lim["neck_zeta"] == (False, False)
    assert lim["plate_zeta"] == lim["plate_freq_ratio"] == (False, False)
    hc = fx.ModelSpec.baseline("linear").plus("tensionless_contact")
    assert [c.name for c in hc.coordinates(CTX)[3:]] == ["hc_blend", "hc_delta_ref_frac"]
    q = hc.kernel_params(np.array([[0.6, 70.0, 0.25, 0.4, 0.5]]), ctx=CTX, impact_velocity=V0)
    assert_allclose(q["hc_delta_ref"], 0.5 * CTX.x_max, rtol=1e-12)
    assert_allclose(q["hc_blend"], 0.4, rtol=1e-12)
    # a blend away from the neutral 0 changes the response
    base = _samples(fx.ModelSpec.baseline("linear"), [0.6, 70.0, 0.25])
    assert np.max(np.abs(_samples(hc, [0.6, 70.0, 0.25, 1.0, 0.5]) - base)) > 0.02 * base.max()
    nan_ctx = fx.ModelContext(0.35, 15.0, 370.0, 0.01)
    with pytest.raises(ModelError, match="needs the reference x_max"):
        hc.kernel_params(np.array([[0.6, 70.0, 0.25, 0.4, 0.5]]), ctx=nan_ctx,
                         impact_velocity=V0)


def test_a_user_effect_is_one_new_module(tmp_path, monkeypatch):
    (tmp_path / "my_preload_effect.py").write_text(textwrap.dedent('''
        import numpy as np
        from pipeline.model.effects import Effect, EffectParam, register

        @register
        class HeavierHead(Effect):
            name = "heavier_head"
            description = "test effect: scales the contact mass"
            def parameters(self, ctx):
                return (EffectParam("head_scale", 0.5, 2.0, 1.0, "-", "mass factor"),)
            def apply(self, params, values, ctx):
                out = dict(params)
                out["mass"] = params["mass"] * np.asarray(values["head_scale"])
                return out
    '''))
    monkeypatch.syspath_prepend(str(tmp_path))
    fx.load_modules(["my_preload_effect"])
    try:
        assert "heavier_head" in fx.names()
        spec = fx.ModelSpec.baseline("linear").plus("heavier_head")
        p = spec.kernel_params(np.array([[0.6, 70.0, 0.25, 1.5]]), ctx=CTX, impact_velocity=V0)
        assert_allclose(p["mass"], 1.5 * 0.6 * 0.35, rtol=1e-12)
    finally:
        fx._REGISTRY.pop("heavier_head", None)
        sys.modules.pop("my_preload_effect", None)
    with pytest.raises(ConfigError, match="cannot import effect module 'no_such_module_x'"):
        fx.load_modules(["no_such_module_x"])


def test_effect_param_bounds_are_checked():
    with pytest.raises(ModelError, match="neutral value 3.0 outside"):
        fx.EffectParam("a", 0.0, 1.0, 3.0)
    with pytest.raises(ModelError, match="bounds must satisfy lo < hi"):
        fx.EffectParam("a", 1.0, 1.0, 1.0)


def test_prebuilt_columns_give_the_same_parameters_and_lag():
    # the diagnosis' simulator builds the column layout once (ModelSpec.columns) and
    # passes it on every call: the kernel parameters and lags must not depend on that
    spec = fx.ModelSpec.baseline("linear").plus("sensor_bandwidth").plus("tensionless_contact")
    cols = spec.columns(CTX)
    c = spec.coordinates(CTX)
    assert cols[0] == len(c)
    # the layout names the coordinates after the 3 base ones, in order, with their owners
    assert [(eff.name, n) for eff, names in cols[1] for n in names] == [
        (co.owner, co.name) for co in c[3:]]
    rng = np.random.default_rng(3)
    c = spec.coordinates(CTX)
    x = np.array([[co.lo + (co.hi - co.lo) * u for co, u in zip(c, rng.random(len(c)))]
                  for _ in range(4)])
    a = spec.kernel_params(x, ctx=CTX, impact_velocity=V0)
    b = spec.kernel_params(x, ctx=CTX, impact_velocity=V0, columns=cols)
    assert a.keys() == b.keys()
    for k in a:
        assert_allclose(b[k], a[k], rtol=0, atol=0)
    assert_allclose(spec.lag(x, ctx=CTX, columns=cols), spec.lag(x, ctx=CTX), rtol=0, atol=0)
    assert np.all(spec.lag(x, ctx=CTX) > 0)  # the sensor's group delay
    with pytest.raises(ModelError, match=f"expected {cols[0]} coordinates per set, got 3"):
        spec.kernel_params(x[:, :3], ctx=CTX, impact_velocity=V0, columns=cols)
    other = fx.ModelSpec.baseline("linear").plus("tensionless_contact").plus("sensor_bandwidth")
    with pytest.raises(ModelError, match=r"columns are for effects \['plate_dynamics', "
                       r"'sensor_bandwidth', 'tensionless_contact'\], not "
                       r"\['plate_dynamics', 'tensionless_contact', 'sensor_bandwidth'\]"):
        other.lag(x, ctx=CTX, columns=cols)
