"""The one estimator registry: names, needs, gain blocks, grids, paper gains, certificates."""

import casadi as ca
import numpy as np
import pytest

from metacal import MetacalError
from metacal.bench import common, tuning
from metacal.sim import sensors
from metacal.symbolic import measurement, observers, registry
from metacal.symbolic.builder import Builder
from metacal.symbolic.estimators import Estimator
from metacal.symbolic.gains import DEFAULT_GAINS, AdaptiveGains, LSGains, ObserverGains
from metacal.symbolic.params import preset

P = preset("paper")


class Rep:
    signals, history, k = ("v",), 1, 4

    def __init__(self):
        z = ca.SX.sym("z", 6)
        self.phi = ca.Function("phi", [z], [ca.tanh(ca.DM(np.ones((4, 6))) @ z)])


def _build(name):
    kw = {}
    if registry.needs(name, registry.REPRESENTATION):
        kw["representation"] = Rep()
    if registry.needs(name, registry.DRAG_MODEL):
        x = ca.SX.sym("x", 13)
        kw["drag_model"] = ca.Function("drag", [x], [x[3:6]])
    return Estimator(name, P, DEFAULT_GAINS, "imu", **kw)


@pytest.mark.parametrize("name", registry.NAMES)
def test_step_function_parameters_are_the_registry_blocks(name):
    est = _build(name)
    assert est.spec.param_names == registry.info(name).blocks
    sizes = [registry.block_size(b, Rep.k) for b in registry.info(name).blocks]
    assert list(est.spec.param_sizes) == sizes
    assert est.spec.step.size1_in(3) == sum(sizes) == est.pvec.shape[1]


def test_hidden_gains_are_named_gains():
    est = _build("meta-ls-fc")
    pv = dict(zip(est.spec.param_names, np.split(est.pvec[0], np.cumsum(est.spec.param_sizes))))
    assert pv["p_max"][0] == pytest.approx(10.0 / 0.01)     # cov_bound / lam
    g = DEFAULT_GAINS.replace(ls=LSGains(lam=0.1, cov_bound=3.0))
    est.reset(1, g)
    pv = dict(zip(est.spec.param_names, np.split(est.pvec[0], np.cumsum(est.spec.param_sizes))))
    assert pv["p_max"][0] == pytest.approx(30.0) and pv["lam"][0] == 0.1
    cl = _build("meta-adapt-fc")
    cl.reset(1, DEFAULT_GAINS.replace(adaptive=AdaptiveGains(theta_max=float("inf"))))
    pv = dict(zip(cl.spec.param_names, np.split(cl.pvec[0], np.cumsum(cl.spec.param_sizes))))
    assert pv["theta_max"][0] == registry.THETA_MAX_NUMERIC
    np.testing.assert_array_equal(pv["K"], (0.02 * DEFAULT_GAINS.observer.L).ravel(order="F"))


def test_builder_refuses_blocks_outside_the_registry():
    b = Builder("do", P, 0.02, "imu")
    with pytest.raises(RuntimeError, match="not in its registry entry"):
        b.param("lam")
    with pytest.raises(RuntimeError, match="not used"):
        b.build(ca.DM.zeros(3))      # K declared by the registry but never used


def test_one_list_everywhere():
    assert observers.ESTIMATOR_NAMES == registry.NAMES
    assert set(observers.NEEDS_MODEL) == {n for n in registry.NAMES if n.startswith("meta-")}
    assert common.METHODS == tuple(n for n in registry.NAMES if n != "meta-ls-window")
    assert set(tuning.GRIDS) == set(registry.NAMES)
    assert tuning.PAPER_GAINS["table1"]["meta-ls-fc"] == {"lam": 0.01, "forgetting": 0.9,
                                                          "L": 2.0}
    assert sensors.TRACKS is measurement.TRACKS
    with pytest.raises(MetacalError, match="unknown estimator 'magic'"):
        registry.info("magic")


def test_sample_time_certificate_kinds():
    ok, _ = registry.sample_time_certified("do", DEFAULT_GAINS, None)
    assert ok
    bad = DEFAULT_GAINS.replace(observer=ObserverGains(L=[120.0] * 3))    # h L = 2.4
    ok, why = registry.sample_time_certified("do", bad, None)
    assert not ok and why.startswith("observer")
    assert registry.sample_time_certified("hold", bad, None)[0]          # no observer
    # dt P n_c k = 0.02 * 1 * 10 * 4 = 0.8 < 2; P = 3 -> 2.4
    assert registry.sample_time_certified("meta-adapt", DEFAULT_GAINS, 4)[0]
    fast = DEFAULT_GAINS.replace(adaptive=AdaptiveGains(P=3.0))
    ok, why = registry.sample_time_certified("meta-adapt", fast, 4)
    assert not ok and "2.4" in why
