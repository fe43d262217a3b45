import dataclasses
import json
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from metacal import MetacalError
from metacal.cli import main as cli_main
from metacal.mpc.dfbc import DFBCGains
from metacal.symbolic import network_bounds as nbm
from metacal.symbolic import stability as st
from metacal.symbolic.error_recursion import simulate_adaptive_error, simulate_observer_error
from metacal.symbolic.gains import DEFAULT_GAINS, AdaptiveGains, Gains, ObserverGains

H = 0.02


def _random_with_abscissa(rng, n, abscissa):
    """Random (n, n) matrix whose eigenvalues have max real part ``abscissa``."""
    A = rng.normal(size=(n, n))
    return A - (np.max(np.linalg.eigvals(A).real) - abscissa) * np.eye(n)


# ---------------------------------------------------------------- LMI vs eigenvalues


def test_svec_is_clarabels_scaled_triangle_and_smat_inverts_it():
    from metacal.symbolic import lmi

    rng = np.random.default_rng(0)
    S, T = (lmi.sym(rng.normal(size=(4, 4))) for _ in range(2))
    v = lmi.svec(S)
    assert v.shape == (10,)
    assert v[:3] == pytest.approx([S[0, 0], math.sqrt(2) * S[0, 1], S[1, 1]])  # column-major
    assert v @ lmi.svec(T) == pytest.approx(np.trace(S @ T))
    np.testing.assert_allclose(lmi.smat(v, 4), S, atol=1e-15)
    np.testing.assert_allclose(lmi.svec(lmi.sym_basis(4)), np.eye(10), atol=1e-15)


def test_a_bisection_step_trusts_only_the_eigenvalue_check(monkeypatch):
    """A candidate the solver calls solved counts only if it proves the LMI: a wrong matrix
    makes the step infeasible (a more conservative result), never a false certificate."""
    from metacal.symbolic import lmi

    A = np.array([[0.9, 0.5], [0.0, 0.8]])
    good = lmi._DiscreteLMI([A])
    assert good.feasible(0.95)
    monkeypatch.setattr(lmi, "_clarabel", lambda c, blocks, eq: (True, np.r_[lmi.svec(
        np.eye(2)), -1.0]))                      # X = I, "s = -1": claims rho = 0.85 works
    assert not lmi._DiscreteLMI([A]).feasible(0.85)   # ||A||_2 > 0.85: X = I proves nothing
    assert lmi._DiscreteLMI([A]).feasible(1.2)        # ... but it does prove rho = 1.2


@pytest.mark.parametrize("seed", range(4))
def test_continuous_lmi_agrees_with_eigenvalues(seed):
    rng = np.random.default_rng(seed)
    n = 2 + seed % 3
    for abscissa in (-0.3, 0.3):  # stable, unstable
        A = _random_with_abscissa(rng, n, abscissa)
        alpha, P = st.lmi_decay_rate(A)
        assert (alpha > 0) == (abscissa < 0)
        assert alpha == pytest.approx(-abscissa, abs=2e-3 * max(1, np.linalg.norm(A, 2)))
        if alpha > 0:  # the returned P is a Lyapunov matrix
            assert np.max(np.linalg.eigvalsh(A.T @ P + P @ A)) < 0


@pytest.mark.parametrize("seed", range(4))
def test_discrete_lmi_agrees_with_spectral_radius(seed):
    rng = np.random.default_rng(100 + seed)
    n = 2 + seed % 3
    for radius in (0.85, 1.15):
        A = rng.normal(size=(n, n))
        A *= radius / np.max(np.abs(np.linalg.eigvals(A)))
        rho, X = st.lmi_contraction(A)
        assert (rho < 1) == (radius < 1)
        assert rho == pytest.approx(radius, abs=5e-3)
        if rho < 1:
            assert np.max(np.linalg.eigvalsh(A.T @ X @ A - X)) < 0


def test_polytopic_lmi_fails_when_a_vertex_is_unstable_and_passes_for_a_common_lyapunov():
    rng = np.random.default_rng(7)
    Q = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    stable = [Q @ np.diag(rng.uniform(-0.9, 0.9, 3)) @ Q.T for _ in range(4)]  # common X = I
    rho, _ = st.lmi_contraction(stable)
    assert rho < 0.9 + 1e-3
    unstable = stable + [Q @ np.diag([1.05, 0.2, 0.1]) @ Q.T]
    assert st.lmi_contraction(unstable)[0] >= 1.0


# ---------------------------------------------------------------- observer


def _bounded_rate_disturbance(rng, T, rate_bar):
    """Smooth (T, 3) disturbance, m/s^2, with ||d_{k+1} - d_k|| <= H * rate_bar exactly."""
    t = np.arange(T) * H
    d = np.zeros((T, 3))
    for f in (0.1, 0.5, 1.3, 3.0):
        d += rng.normal(size=3) * np.sin(2 * np.pi * f * t[:, None] + rng.uniform(0, 6, 3))
    d += 0.5 * t[:, None] * rng.normal(size=3)
    step = np.linalg.norm(np.diff(d, axis=0), axis=1).max()
    return d * (H * rate_bar / step)


@pytest.mark.parametrize("L", [np.diag([4.0, 6.0, 10.0]),
                               np.array([[5.0, 2.0, 0.0], [-1.0, 4.0, 1.0], [0.0, 0.5, 3.0]])])
def test_simulated_observer_error_stays_inside_certified_bound(L):
    rng = np.random.default_rng(1)
    gdot, nbar = 5.0, 0.2
    obs = ObserverGains(L)
    cert = st.certify_observer(obs, H, gdot, nbar)
    assert cert.certified
    T = 3000
    d = _bounded_rate_disturbance(rng, T, gdot)
    n = rng.normal(size=(T, 3))
    n *= nbar / np.linalg.norm(n, axis=1).max()
    e = simulate_observer_error(obs.discrete_gain(H), d, n)
    err = np.linalg.norm(e, axis=1)
    kappa, rho, bound = cert.bounds["kappa"], cert.contraction, cert.bounds["e_ultimate_m_s2"]
    envelope = math.sqrt(kappa) * rho ** np.arange(T) * err[0] + bound
    assert np.all(err <= envelope + 1e-9)
    assert err[T // 2:].max() > 0.05 * bound  # the bound is not vacuous


def test_ramp_attains_the_bound_and_a_weaker_gain_violates_it():
    gdot, T = 5.0, 2000
    d = np.outer(np.arange(T) * H * gdot, [1.0, 0.0, 0.0])  # worst case: constant rate
    strong = ObserverGains([4.0, 4.0, 4.0])
    bound = st.certify_observer(strong, H, gdot).bounds["e_ultimate_m_s2"]
    assert bound == pytest.approx(gdot / 4.0)
    e_strong = np.linalg.norm(simulate_observer_error(strong.discrete_gain(H), d), axis=1)
    assert e_strong.max() <= bound + 1e-9 and e_strong[-1] > 0.999 * bound
    weak = ObserverGains([2.0, 2.0, 2.0])  # outside the L = 4 certificate
    e_weak = np.linalg.norm(simulate_observer_error(weak.discrete_gain(H), d), axis=1)
    assert e_weak.max() > 1.9 * bound
    assert e_weak.max() <= st.certify_observer(weak, H, gdot).bounds["e_ultimate_m_s2"] + 1e-9


def test_gain_stable_in_continuous_time_but_not_at_the_sample_time_is_rejected():
    obs = ObserverGains([120.0, 120.0, 120.0])  # h L = 2.4: |1 - h L| = 1.4
    assert st.certify_observer_continuous(obs.L, 5.0).certified
    cert = st.certify_observer(obs, H, 5.0)
    assert not cert.certified
    assert cert.contraction == pytest.approx(1.4)
    assert "stable in continuous time" in cert.limiting
    # and the recursion does diverge
    rng = np.random.default_rng(2)
    d = _bounded_rate_disturbance(rng, 200, 5.0)
    e = simulate_observer_error(obs.discrete_gain(H), d)
    assert np.linalg.norm(e[-1]) > 1e6
    # the same L is fine with the exact discretisation or at a shorter sample time
    assert st.certify_observer(dataclasses.replace(obs, discretization="exact"), H, 5.0).certified
    assert st.certify_observer(obs, 0.005, 5.0).certified
    # a general (non-symmetric) gain takes the LMI path and is rejected too
    L = np.array([[110.0, 30.0, 0.0], [0.0, 110.0, 0.0], [0.0, 0.0, 110.0]])
    assert st.certify_observer_continuous(L, 5.0).certified
    assert not st.certify_observer(ObserverGains(L), H, 5.0).certified


def test_continuous_certificate_symmetric_closed_form_and_general_lmi():
    c = st.certify_observer_continuous(np.diag([3.0, 5.0, 7.0]), 6.0)
    assert c.decay_rate == 3.0 and c.bounds["e_ultimate_m_s2"] == pytest.approx(2.0)
    L = np.array([[3.0, 1.0, 0.0], [0.0, 4.0, 2.0], [0.5, 0.0, 5.0]])
    c = st.certify_observer_continuous(L, 6.0)
    assert c.certified
    assert c.decay_rate == pytest.approx(np.min(np.linalg.eigvals(L).real), rel=1e-3)
    assert not st.certify_observer_continuous(-L, 6.0).certified


# ---------------------------------------------------------------- adaptive law


def _adaptive_scenario(k, T, rng):
    t = np.arange(T) * H
    z = np.stack([np.sin(2 * np.pi * f * t + p) for f, p in zip((2.3, 3.7, 1.1)[:k], (0, 1, 2))], 1)
    phi = np.tanh(1.5 * z + 0.3)
    theta_star = np.tile(rng.normal(size=3 * k), (T, 1)) + 0.3 * np.sin(0.2 * t)[:, None]
    Phis = np.stack([st.phi_block(p) for p in phi])
    gamma = 0.05 * np.stack([np.sin(1.7 * t), np.cos(1.3 * t), np.sin(0.9 * t)], 1)
    d = np.einsum("tai,ti->ta", Phis, theta_star) + gamma
    return phi, theta_star, gamma, d


def _measured_assumptions(phi, theta_star, gamma, n_c):
    T, k = phi.shape
    grams = [sum(np.outer(p, p) for p in phi[j - n_c + 1:j + 1]) for j in range(n_c - 1, T)]
    eig = np.array([np.linalg.eigvalsh(G) for G in grams])
    return st.AdaptiveAssumptions(
        phi_bar=np.abs(phi).max(0),
        phi_rate_bar=np.linalg.norm(np.diff(phi, axis=0), axis=1).max() / H,
        s_min=eig[:, 0].min(), s_max=eig[:, -1].max(),
        gamma_bar=np.linalg.norm(gamma, axis=1).max(),
        gamma_dot_bar=np.linalg.norm(np.diff(gamma, axis=0), axis=1).max() / H,
        theta_dot_bar=np.linalg.norm(np.diff(theta_star, axis=0), axis=1).max() / H,
        theta_star_bar=np.linalg.norm(theta_star, axis=1).max())


def test_adaptive_certificate_bounds_simulated_errors():
    rng = np.random.default_rng(3)
    k, T = 2, 4000
    phi, theta_star, gamma, d = _adaptive_scenario(k, T, rng)
    gains = DEFAULT_GAINS.replace(adaptive=AdaptiveGains(P=3.0, n_c=10, theta_max=1e3))
    a = _measured_assumptions(phi, theta_star, gamma, gains.adaptive.n_c)
    cert = st.certify_adaptive(gains, a)
    assert cert.certified, cert.limiting
    assert cert.details["rho_joint_lmi"] == pytest.approx(cert.details["rho_theta"], abs=2e-3)
    e, te = simulate_adaptive_error(gains, phi, d, theta_star)
    k0 = gains.adaptive.n_c  # excitation holds once the buffer is full
    steps = np.arange(T - k0)
    rho = cert.details["rho_theta"]
    te_env = rho ** steps * np.linalg.norm(te[k0]) + cert.bounds["theta_err_ultimate"]
    assert np.all(np.linalg.norm(te[k0:], axis=1) <= te_env)
    tail = slice(T // 2, T)
    assert np.linalg.norm(e[tail], axis=1).max() <= cert.bounds["e_ultimate_m_s2"]
    # and the law does learn: theta error shrinks by orders of magnitude
    assert np.linalg.norm(te[tail], axis=1).max() < 0.05 * np.linalg.norm(te[0])


def test_adaptive_gain_overshooting_at_the_sample_time_is_rejected_and_diverges():
    k, T, n_c = 2, 400, 10
    phi = np.ones((T, k))  # saturated features: G = n_c 11^T, lambda_max = n_c k = 20
    theta_star = np.tile([1.0, -1.0, 0.5, 0.2, 0.0, 0.3], (T, 1))
    d = np.einsum("tai,ti->ta", np.stack([st.phi_block(p) for p in phi]), theta_star)
    a = st.AdaptiveAssumptions(phi_bar=np.ones(k), phi_rate_bar=0.0, s_min=0.0, s_max=20.0,
                               gamma_bar=0.0, gamma_dot_bar=0.0, theta_dot_bar=0.0)
    bad = DEFAULT_GAINS.replace(adaptive=AdaptiveGains(P=6.0, n_c=n_c, leakage=0.1))  # h P s = 2.4
    cert = st.certify_adaptive(bad, a)
    assert not cert.certified and "overshoots" in cert.limiting
    _, te = simulate_adaptive_error(bad, phi, d, theta_star)
    assert np.linalg.norm(te[-1]) > 10 * np.linalg.norm(te[0])  # grows to the projection
    good = DEFAULT_GAINS.replace(adaptive=AdaptiveGains(P=3.0, n_c=n_c, leakage=0.1))
    assert st.certify_adaptive(good, a).certified
    _, te = simulate_adaptive_error(good, phi, d, theta_star)
    assert np.linalg.norm(te[-1]) < np.linalg.norm(te[0])


def test_default_gains_adaptive_verdict_matches_the_euler_limit():
    a = st.AdaptiveAssumptions(phi_bar=np.ones(3), phi_rate_bar=1.0, s_min=1.0, gamma_bar=0.5,
                               gamma_dot_bar=5.0, theta_dot_bar=0.1)
    # P = 4, n_c = 10, k = 3: h P s_max = 0.02 * 4 * 30 = 2.4 > 2
    bad = DEFAULT_GAINS.replace(adaptive=AdaptiveGains(P=4.0))
    c = st.certify_adaptive(bad, a, joint_lmi=False)
    assert not c.certified and c.contraction == pytest.approx(1.4)
    # the defaults (P = 1: h P s_max = 0.6) are certified
    assert st.certify_adaptive(DEFAULT_GAINS, a, joint_lmi=False).certified


def test_joint_lmi_general_gain_matches_block_triangular_eigenvalues():
    # one vertex (phi_rate = 0, s_min = s_max, phi box degenerate is not allowed: use k = 1):
    # the joint LMI contraction equals the max of the diagonal blocks' spectral radii.
    L = np.array([[6.0, 2.0, 0.0], [0.0, 5.0, 0.0], [1.0, 0.0, 4.0]])
    gains = Gains(observer=ObserverGains(L), adaptive=AdaptiveGains(P=2.0, n_c=5))
    a = st.AdaptiveAssumptions(phi_bar=np.array([0.8]), phi_rate_bar=0.5, s_min=1.5, s_max=3.2,
                               gamma_bar=0.1, gamma_dot_bar=1.0, theta_dot_bar=0.0)
    c = st.certify_adaptive(gains, a)
    K = gains.observer.discrete_gain(H)
    r_e = np.max(np.abs(np.linalg.eigvals(np.eye(3) - K)))
    r_th = 1 - H * 2.0 * 1.5
    assert c.certified
    assert c.details["rho_joint_lmi"] >= max(r_e, r_th) - 1e-6
    assert c.details["rho_joint_lmi"] == pytest.approx(max(r_e, r_th), abs=5e-3)


# ---------------------------------------------------------------- network bounds, loop, synthesis


def test_network_bounds_hold_on_samples():
    rng = np.random.default_rng(4)
    layers = [(rng.normal(size=(16, 6)), rng.normal(size=16)), (rng.normal(size=(3, 16)) * 0.2,
                                                               rng.normal(size=3) * 0.1)]

    def net(z):
        y = z
        for W, b in layers:
            y = np.tanh(W @ y + b)
        return y

    nb = nbm.network_bounds(layers, input_rate=2.0)
    assert np.all(nb.phi_bar < 1.0) and nb.k == 3
    zs = rng.normal(size=(500, 6)) * 10
    assert np.all(np.abs([net(z) for z in zs]) <= nb.phi_bar + 1e-12)
    for z in zs[:100]:
        dz = rng.normal(size=6) * 1e-6
        lip = nb.lipschitz * np.linalg.norm(dz) * (1 + 1e-6)
        assert np.linalg.norm(net(z + dz) - net(z)) <= lip
    assert nb.phi_rate_bar == pytest.approx(2.0 * nb.lipschitz)
    with pytest.raises(MetacalError):
        nbm.network_bounds([(np.ones((3, 2)), np.ones(2))], 1.0)


@pytest.mark.parametrize("kp, kv", [(2.0, 8.0), (1.4, 5.6), (4.0, 1.0), (9.0, 6.0)])
def test_loop_peak_gain_equals_impulse_response_l1_norm(kp, kv):
    import scipy.signal as ss

    t = np.linspace(0, 100, 50001)
    _, y = ss.impulse(([1.0], [1.0, kv, kp]), T=t)
    l1 = np.trapezoid(np.abs(y), t)
    assert st.second_order_peak_gain(kp, kv) == pytest.approx(l1, rel=1e-3)
    assert st.second_order_peak_gain(kp, kv) >= 1 / kp - 1e-12


def test_loop_certificate_dfbc_gains():
    c = st.certify_loop(DFBCGains(), e_d_bound=1.0)
    assert c.certified
    assert c.bounds["peak_gain_e_d_to_e_p_s2"] == pytest.approx([0.5, 0.5, 1 / 1.4])
    assert c.decay_rate == pytest.approx(4 - math.sqrt(14), rel=1e-3)  # slow pole of s^2+8s+2
    # DFBCGains refuses kp <= 0; any object with kp and kv is certified as given
    assert not st.certify_loop(SimpleNamespace(kp=(2.0, -1.0, 1.4), kv=(8.0, 8.0, 5.6))).certified
    # the certificate is of the gains object it is given, not of a copy
    other = st.certify_loop(DFBCGains(kp=(3.0, 3.0, 3.0), kv=(4.0, 4.0, 4.0)))
    assert other.details["kp"] == [3.0] * 3 and other.details["kv"] == [4.0] * 3
    assert other.bounds["dc_gain_s2"] == pytest.approx([1 / 3.0] * 3)


def test_synthesis_maximises_rate_under_the_noise_limit(tmp_path):
    g = st.synthesize_gains(H, k_max=0.4, s_min=1.0, s_max=30.0)
    assert np.linalg.norm(g.observer.discrete_gain(H), 2) == pytest.approx(0.4)
    assert H * g.adaptive.P * 30.0 <= 0.4 + 1e-12
    path = tmp_path / "syn.toml"
    g.save_toml(path)
    g2 = Gains.load_toml(path)
    rate = st.certify_observer(g2.observer, H, 5.0).decay_rate
    for scale in (0.9, 1.1):  # slower below; above, the noise limit is violated
        other = ObserverGains(np.asarray(g.observer.L) * scale)
        if scale < 1:
            assert st.certify_observer(other, H, 5.0).decay_rate < rate
        else:
            assert np.linalg.norm(other.discrete_gain(H), 2) > 0.4
    a = st.AdaptiveAssumptions(phi_bar=np.ones(3), phi_rate_bar=1.0, s_min=1.0, gamma_bar=0.5,
                               gamma_dot_bar=5.0, theta_dot_bar=0.1)
    assert st.certify(g2, dfbc=DFBCGains(), adaptive=a, joint_lmi=False).certified


# ---------------------------------------------------------------- CLI


def _cli(capsys, *argv):
    try:
        code = cli_main(["verify", *argv])
    except SystemExit as exc:      # argparse: a flag value its type refuses
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err


def test_cli_json_and_exit_codes(capsys, tmp_path):
    code, out, _ = _cli(capsys, "--no-adaptive", "--json")
    d = json.loads(out)
    assert code == 0 and d["certified"] is True
    assert d["parts"]["observer_discrete"]["contraction_per_step"] == pytest.approx(0.92)
    assert d["parts"]["observer_discrete"]["bounds"]["e_ultimate_m_s2"] == pytest.approx(1.25)
    code, out, _ = _cli(capsys, "--no-joint-lmi", "--json")  # default P = 1 is certified
    assert code == 0 and json.loads(out)["parts"]["adaptive"]["certified"]
    fast = tmp_path / "p4.toml"
    DEFAULT_GAINS.replace(adaptive=AdaptiveGains(P=4.0)).save_toml(fast)
    code, out, _ = _cli(capsys, "--gains", str(fast), "--no-joint-lmi", "--json")  # overshoots
    d = json.loads(out)
    assert code == 1 and not d["parts"]["adaptive"]["certified"]
    path = tmp_path / "g.toml"
    DEFAULT_GAINS.replace(observer=ObserverGains([120.0] * 3)).save_toml(path)
    code, out, _ = _cli(capsys, "--gains", str(path), "--no-adaptive")
    assert code == 1 and "NOT CERTIFIED" in out
    code, out, _ = _cli(capsys, "--gains", str(path), "--dt", "0.005", "--no-adaptive", "--json")
    assert code == 0 and json.loads(out)["dt_s"] == 0.005


@pytest.mark.parametrize("argv, match", [
    (["--gains", "/nonexistent.toml"], "not found"),
    (["--gains", "BAD"], "unknown gains key"),
    (["--dt", "-1"], "--dt"),
    (["--noise", "-0.1"], "--noise"),
])
def test_cli_bad_input_is_one_line_exit_2(capsys, tmp_path, argv, match):
    bad = tmp_path / "bad.toml"
    bad.write_text("gain = 3\n")
    argv = [str(bad) if a == "BAD" else a for a in argv]
    code, _, err = _cli(capsys, *argv)
    assert code == 2 and match in err and err.count("\n") == 1


def test_cli_model_bounds_from_artifact(capsys, tmp_path):
    from metacal.symbolic import representation as rp
    code, _, err = _cli(capsys, "--model", str(tmp_path / "missing"))
    assert code == 2 and "not found" in err
    rng = np.random.default_rng(5)
    n_z, k = 6, 2  # velocity window, M = 1
    weights = {"W0": rng.normal(size=(8, n_z)) * 0.3, "b0": rng.normal(size=8) * 0.1,
               "W1": rng.normal(size=(k, 8)) * 0.3, "b1": rng.normal(size=k) * 0.1,
               "x_mean": np.zeros(n_z), "x_std": np.full(n_z, 2.0)}
    meta = {"kind": "phi", "signals": ["v"], "history": 1, "k": k,
            "architecture": {"activation": "tanh", "output_activation": "tanh",
                             "layers": [n_z, 8, k]}}
    rp.save_artifact(tmp_path / "model", weights, meta)
    code, out, err = _cli(capsys, "--model", str(tmp_path / "model"), "--json",
                          "--input-rate", "5.0")
    assert code in (0, 1), err
    a = json.loads(out)["assumptions"]["adaptive"]
    nb = nbm.network_bounds([(weights["W0"], weights["b0"]), (weights["W1"], weights["b1"])],
                           math.sqrt(2) * 5.0, input_scale=2.0)
    assert a["phi_bar"] == pytest.approx(nb.phi_bar.tolist())
    assert a["phi_rate_bar_1_s"] == pytest.approx(nb.phi_rate_bar)
    assert max(a["phi_bar"]) < 1.0


def test_cli_synthesize_writes_certified_gains(capsys, tmp_path):
    out_path = tmp_path / "syn.toml"
    code, out, _ = _cli(capsys, "--synthesize", str(out_path), "--k-max", "0.3", "--json",
                        "--no-joint-lmi")
    assert code == 0 and json.loads(out)["certified"]
    g = Gains.load_toml(out_path)
    assert np.diag(g.observer.L) == pytest.approx([15.0] * 3)


# ---------------------------------------------------------------- notebooks and gains file

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def test_shipped_gains_file_equals_defaults():
    assert Gains.load_toml(EXAMPLES / "gains_default.toml") == DEFAULT_GAINS


NOTEBOOKS = ["verify_observer_gain", "verify_adaptive_law", "verify_sample_time"]


def _cells(nb) -> list[tuple[str, str]]:
    return [(c.cell_type, c.source.strip()) for c in nb.cells]


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_in_sync_with_its_source(name):
    """The shipped .ipynb (plain Jupyter) has the cells of its jupytext source
    (regenerate with ``make notebooks``)."""
    import jupytext
    import nbformat

    ipynb = nbformat.read(EXAMPLES / f"{name}.ipynb", as_version=4)
    assert _cells(ipynb) == _cells(jupytext.read(EXAMPLES / f"{name}.py"))
    assert len(ipynb.cells) >= 3
    assert not [c for c in ipynb.cells if c.cell_type == "code" and c.get("outputs")]


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_executes(name, monkeypatch):
    """The shipped .ipynb runs top to bottom in a Jupyter kernel and draws its figure."""
    import nbclient
    import nbformat

    monkeypatch.setenv("METACAL_SMOKE", "1")
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    nb = nbformat.read(EXAMPLES / f"{name}.ipynb", as_version=4)
    nbclient.NotebookClient(nb, timeout=120, kernel_name="python3",
                            resources={"metadata": {"path": str(EXAMPLES)}}).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    assert any(o.get("output_type") == "display_data" for o in outputs)  # a plot was drawn


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_example_main_smoke(name, tmp_path, monkeypatch):
    import importlib.util

    monkeypatch.setenv("MPLBACKEND", "Agg")
    spec = importlib.util.spec_from_file_location(f"_ex_{name}", EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--smoke", "--out", str(tmp_path)]) == 0
    assert list(tmp_path.glob("*.png"))


def test_casadi_do_estimator_error_stays_inside_the_certificate():
    """The architect's CasADi DO (imu track, update with the current sample) vs the bound."""
    from metacal.symbolic import estimators as est_mod
    from metacal.symbolic.measurement import Measurement
    from metacal.symbolic.params import preset

    T, gdot = 600, 5.0
    t = np.arange(T) * H
    d = (np.outer(np.minimum(t, 6.0) * gdot, [1.0, 0.0, 0.0]) + 0.5
         + 0.3 * np.sin(2 * np.pi * 0.7 * t)[:, None] * np.array([0.0, 1.0, 1.0]))
    rate = np.linalg.norm(np.diff(d, axis=0), axis=1).max() / H
    for L, certified in (([4.0] * 3, True), ([120.0] * 3, False)):
        gains = DEFAULT_GAINS.replace(observer=ObserverGains(L))
        cert = st.certify_observer(gains.observer, H, rate)
        assert cert.certified == certified
        est = est_mod.Estimator("do", preset("paper"), gains, track="imu")
        est.reset(1)
        e = np.empty(T)
        for k in range(T):  # level attitude, zero thrust: d_meas = specific force = d
            m = Measurement(t[k], np.zeros((1, 3)), np.zeros((1, 3)), np.array([[1.0, 0, 0, 0]]),
                            np.zeros((1, 3)), d[k][None])
            e[k] = np.linalg.norm(np.asarray(est.step(m, np.zeros((1, 4)))).ravel() - d[k])
        if certified:
            env = cert.contraction ** np.arange(T) * e[0] + cert.bounds["e_ultimate_m_s2"]
            assert np.all(e <= env + 1e-9) and e[T // 2] > 0.5 * cert.bounds["e_ultimate_m_s2"]
        else:
            assert e.max() > 50.0  # diverges until the estimator's clip


def test_joint_lmi_too_large_for_the_solver_is_refused_not_run(capsys):
    """The joint LMI has 2^k vertices per Gram level: with the shipped 13-feature basis and
    the gains it carries (whose cascade certificate holds) it used to run for over 10 minutes
    at 9 GB. It is refused in one line (exit 2), and --no-joint-lmi certifies the cascade."""
    from metacal.cli import main as cli_main
    from metacal.symbolic import representation as rp

    model = rp.default_model_dir()
    args = ["verify", "--model", str(model), "--envelope", "5",
            "--gains", str(model / "gains" / "imu" / "meta-adapt-fc.toml")]
    assert cli_main(args) == 2
    err = capsys.readouterr().err.strip()
    assert "1.638e+04 vertices" in err
    assert "--no-joint-lmi" in err and len(err.splitlines()) == 1
    assert cli_main([*args, "--no-joint-lmi"]) == 0
    assert "CERTIFIED" in capsys.readouterr().out
