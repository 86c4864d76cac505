"""Parameters, validation naming the field, YAML loading, and the model hash (sim.params)."""

import warnings

import numpy as np
import pytest

from sim.beam import stencil
from common.errors import ModelWarning, ParameterError
from sim.params import BeamParams, ModelSpec


def test_table_I_defaults_in_SI():
    p = BeamParams()
    assert (p.E, p.rho, p.D, p.L, p.A_c, p.I) == (5.0e3, 1.1e3, 0.05, 1.0, 19.6e-4, 30.7e-8)
    # printed A_c and I agree with pi D^2 / 4 and pi D^4 / 64 to the printed digits
    assert p.A_c == pytest.approx(np.pi * p.D ** 2 / 4, rel=2e-3)
    assert p.I == pytest.approx(np.pi * p.D ** 4 / 64, rel=2e-3)
    assert ModelSpec().n == 40 and ModelSpec().bc == "paper" and ModelSpec().damping == 0.0


@pytest.mark.parametrize("field,value", [("E", -1.0), ("rho", 0.0), ("D", float("nan")),
                                         ("L", float("inf")), ("A_c", "big"), ("I", True)])
def test_bad_beam_parameter_names_the_field(field, value):
    with pytest.raises(ParameterError) as ei:
        BeamParams(**{field: value})
    assert ei.value.field == field
    assert str(ei.value).startswith(f"{field}=")


@pytest.mark.parametrize("kw,field", [({"n": 2}, "n"), ({"n": 3.0}, "n"), ({"bc": "pinned"}, "bc"),
                                      ({"damping": -0.1}, "damping"), ({"damping": float("nan")}, "damping"),
                                      ({"damping_model": "rayleigh"}, "damping_model")])
def test_bad_model_spec_names_the_field(kw, field):
    with pytest.raises(ParameterError) as ei:
        ModelSpec(**kw)
    assert ei.value.field == field
    with pytest.raises(ValueError):  # catchable as the builtin
        ModelSpec(**kw)


def test_stencil_validates_through_model_spec():
    with pytest.raises(ParameterError, match="^n=2"):
        stencil(2)
    with pytest.raises(ParameterError, match="^bc='free'"):
        stencil(10, "free")


def test_numpy_scalars_accepted():
    s = ModelSpec(params=BeamParams(E=np.float64(5e3)), n=np.int64(40))
    assert s.n == 40 and type(s.n) is int
    assert s.hash == ModelSpec().hash


def test_euler_bernoulli_warning():
    with pytest.warns(ModelWarning, match="20 D"):
        BeamParams(L=0.5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        BeamParams(L=1.0)  # exactly 20 D: no warning


def test_yaml_loading(tmp_path):
    f = tmp_path / "gel.yaml"
    f.write_text("beam:\n  E: 8000.0\n  rho: 1200\n")
    p = BeamParams.from_yaml(f)
    assert p.E == 8000.0 and p.rho == 1200.0 and p.L == 1.0
    f.write_text("E: 5000\nYoung: 3\n")
    with pytest.raises(ParameterError) as ei:
        BeamParams.from_yaml(f)
    assert ei.value.field == "Young"
    f.write_text("E: -3\n")
    with pytest.raises(ParameterError, match="^E=-3"):
        BeamParams.from_yaml(f)
    f.write_text("E: [1, 2\n")
    with pytest.raises(ParameterError) as ei:
        BeamParams.from_yaml(f)
    assert ei.value.field == "params_yaml"


def test_model_hash_canonical():
    a = ModelSpec()
    assert a.hash == ModelSpec(params=BeamParams(), n=40, bc="paper").hash
    assert a.hash.startswith("sha256:") and len(a.hash) == 7 + 64
    others = {ModelSpec(n=41).hash, ModelSpec(bc="clamped").hash, ModelSpec(damping=0.01).hash,
              ModelSpec(params=BeamParams(E=5001.0)).hash}
    assert len(others) == 4 and a.hash not in others
    # the damping model does not matter while there is no damping
    assert ModelSpec(damping_model="modal").hash == a.hash
    assert (ModelSpec(damping=0.01, damping_model="modal").hash
            != ModelSpec(damping=0.01, damping_model="kelvin_voigt").hash)
    # stable across processes: fixed canonical text
    assert a.canonical() == ('{"bc":"paper","damping":"0.0","damping_model":"none","n":40,"params":'
                             '{"A_c":"0.00196","D":"0.05","E":"5000.0","I":"3.07e-07","L":"1.0","rho":"1100.0"}}')
