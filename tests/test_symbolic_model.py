import casadi as ca
import numpy as np
import pytest

from metacal import MetacalError
from metacal.symbolic import quadrotor as quad
from metacal.symbolic import rotations as rot
from metacal.symbolic.params import GRAVITY, PRESETS, QuadParams, preset

P = preset("paper")


def f_num(x, u, d, params=P):
    return np.array(quad.build_dynamics(params)(x, u, d)).ravel()


def random_state(rng):
    x = np.zeros(13)
    x[quad.STATE.p] = rng.normal(size=3)
    x[quad.STATE.v] = rng.normal(size=3)
    q = rng.normal(size=4)
    x[quad.STATE.q] = q / np.linalg.norm(q)
    x[quad.STATE.omega] = rng.normal(size=3)
    return x


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_free_fall_is_exactly_gravity(name):
    params = PRESETS[name]
    rng = np.random.default_rng(0)
    x = random_state(rng)
    x[quad.STATE.omega] = 0
    xdot = f_num(x, np.zeros(4), np.zeros(3), params)
    assert np.array_equal(xdot[quad.STATE.v], [0.0, 0.0, -GRAVITY])
    assert np.array_equal(xdot[quad.STATE.p], x[quad.STATE.v])


def test_hover_thrust_gives_zero_acceleration():
    xdot = f_num(quad.hover_state((1, 2, 3)), quad.hover_input(P), np.zeros(3))
    np.testing.assert_allclose(xdot, 0.0, atol=1e-14)


def test_free_fall_discrete_matches_kinematics():
    # catches a mass division applied twice (docs/paper.md 8.5): the RK4 map is exact here
    step = quad.build_discrete_dynamics(P, 0.02)
    x = quad.hover_state((0, 0, 10))
    for _ in range(50):
        x = np.array(step(x, np.zeros(4), np.zeros(3))).ravel()
    t = 1.0
    np.testing.assert_allclose(x[quad.STATE.p], [0, 0, 10 - 0.5 * GRAVITY * t**2], atol=1e-10)
    np.testing.assert_allclose(x[quad.STATE.v], [0, 0, -GRAVITY * t], atol=1e-10)


def test_thrust_scales_with_inverse_mass():
    heavy = P.replace(mass=2 * P.mass)
    u = np.full(4, 3.0)
    a1 = f_num(quad.hover_state(), u, np.zeros(3))[5] + GRAVITY
    a2 = f_num(quad.hover_state(), u, np.zeros(3), heavy)[5] + GRAVITY
    np.testing.assert_allclose(a1, 12.0 / P.mass)
    np.testing.assert_allclose(a2, a1 / 2)


@pytest.mark.parametrize("rotor,signs", [(0, (1, -1, 1)), (1, (1, 1, -1)),
                                         (2, (-1, 1, 1)), (3, (-1, -1, -1))])
def test_rotor_torque_signs(rotor, signs):
    u = quad.hover_input(P).copy()
    u[rotor] += 0.1
    wdot = f_num(quad.hover_state(), u, np.zeros(3))[quad.STATE.omega]
    assert np.all(np.sign(wdot) == np.array(signs))


def test_positive_roll_rate_from_left_rotors():
    # more thrust on the left (y > 0) rotors lifts the left side: positive roll rate
    u = quad.hover_input(P).copy()
    u[[0, 1]] += 0.1
    wdot = f_num(quad.hover_state(), u, np.zeros(3))[quad.STATE.omega]
    assert wdot[0] > 0 and abs(wdot[1]) < 1e-12


def test_mixer_and_inverse_compose_to_identity():
    for params in PRESETS.values():
        A = quad.mixer_matrix(params)
        np.testing.assert_allclose(quad.mixer_inverse(params) @ A, np.eye(4), atol=1e-12)
        np.testing.assert_allclose(A @ quad.mixer_inverse(params), np.eye(4), atol=1e-12)


def test_dynamics_affine_in_disturbance():
    rng = np.random.default_rng(1)
    x, u = random_state(rng), rng.uniform(0, 6, 4)
    d1, d2 = rng.normal(size=3), rng.normal(size=3)
    base = f_num(x, u, np.zeros(3))
    E = np.zeros((13, 3))
    E[quad.STATE.v] = np.eye(3)
    for d in (d1, d2, 2.5 * d1 - d2):
        np.testing.assert_allclose(f_num(x, u, d), base + E @ d, atol=1e-12)
    _, _, Ejac = quad.build_linearization(P)(x, u, d1)
    np.testing.assert_allclose(np.array(Ejac), E, atol=1e-14)


def _central_fd(fun, z, h=1e-6):
    cols = []
    for i in range(z.size):
        dz = np.zeros_like(z)
        dz[i] = h
        cols.append((fun(z + dz) - fun(z - dz)) / (2 * h))
    return np.stack(cols, axis=1)


@pytest.mark.parametrize("dt", [None, 0.02])
def test_jacobians_match_finite_differences(dt):
    rng = np.random.default_rng(2)
    x, u, d = random_state(rng), rng.uniform(0, 6, 4), rng.normal(size=3)
    fn = quad.build_dynamics(P) if dt is None else quad.build_discrete_dynamics(P, dt)
    A, B, E = (np.array(m) for m in quad.build_linearization(P, dt)(x, u, d))
    ev = lambda xx, uu, dd: np.array(fn(xx, uu, dd)).ravel()
    # the discrete map renormalizes q, so differentiate it only along the unit sphere's chart:
    # finite differences in x are taken on the raw map and compared entry by entry
    np.testing.assert_allclose(A, _central_fd(lambda z: ev(z, u, d), x), atol=2e-6, rtol=1e-5)
    np.testing.assert_allclose(B, _central_fd(lambda z: ev(x, z, d), u), atol=2e-6, rtol=1e-5)
    np.testing.assert_allclose(E, _central_fd(lambda z: ev(x, u, z), d), atol=2e-6, rtol=1e-5)


def test_quaternion_norm_preserved_spinning():
    step = quad.build_discrete_dynamics(P, 0.01).expand()
    x = quad.hover_state()
    x[quad.STATE.omega] = [3.0, -2.0, 5.0]
    u = quad.hover_input(P) + np.array([0.01, -0.02, 0.015, 0.0])
    F = step.mapaccum(10_000)
    traj = np.array(F(x, u, np.zeros(3)))
    norms = np.linalg.norm(traj[quad.STATE.q, :], axis=0)
    assert np.max(np.abs(norms - 1)) < 1e-9


def test_hover_linearization_structure():
    A, B, E = quad.linearize_hover(P)
    # dv/dq: tilting about body x (q_x) tips thrust toward -y in world
    assert A[4, 7] < 0 and A[3, 8] > 0
    np.testing.assert_allclose(A[0:3, 3:6], np.eye(3))
    np.testing.assert_allclose(B[5], np.full(4, 1 / P.mass))


def test_plant_step_reports_true_disturbance():
    heavy = 1.13
    plant = quad.build_plant_step(P, 0.02)
    x = quad.hover_state()
    x[quad.STATE.v] = [1.0, 0.0, 0.0]
    u = quad.hover_input(P)
    f_ext = np.array([1.0, 1.0, 0.0])
    drag = np.array([0.6, 0.6, 0.1])
    _, d_true, acc = plant(x, u, f_ext, heavy, P.inertia, drag)
    T = 4 * P.hover_thrust
    expected = np.array([0, 0, T / heavy - T / P.mass]) + f_ext / heavy - drag * [1, 0, 0]
    np.testing.assert_allclose(np.array(d_true).ravel(), expected, atol=1e-12)
    np.testing.assert_allclose(np.array(acc).ravel(),
                               expected + [0, 0, GRAVITY] + [0, 0, 0], atol=1e-12)


def test_rotations_roundtrip():
    rng = np.random.default_rng(3)
    q = rng.normal(size=(50, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q *= np.sign(q[:, :1])
    R = rot.rotation_matrix_from_quaternion_wxyz(q)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape),
                               atol=1e-12)
    np.testing.assert_allclose(rot.quaternion_wxyz_from_rotation_matrix(R), q, atol=1e-12)
    eul = rot.euler_zyx_from_quaternion_wxyz(q)
    q_back = rot.quaternion_wxyz_from_euler_zyx(*eul.T)
    np.testing.assert_allclose(q_back * np.sign(q_back[:, :1]), q, atol=1e-12)  # q ~ -q
    # product matches matrix composition; casadi and numpy agree
    R12 = rot.rotation_matrix_from_quaternion_wxyz(rot.quat_multiply(q[:-1], q[1:]))
    np.testing.assert_allclose(R12, R[:-1] @ R[1:], atol=1e-12)
    qs = ca.SX.sym("q", 4)
    Rf = ca.Function("R", [qs], [rot.rotation_matrix_from_quaternion_wxyz(qs)])
    np.testing.assert_allclose(np.array(Rf(q[0])), R[0], atol=1e-14)
    np.testing.assert_allclose(rot.vee(rot.skew(np.array([1.0, 2, 3]))), [1, 2, 3])


def test_params_validation_and_toml(tmp_path):
    path = tmp_path / "v.toml"
    P.save_toml(path)
    assert QuadParams.load_toml(path) == P
    bad = [
        "[vehicle]\nmass = -1.0\n",
        "[vehicle]\ninertia = [1e-3, 0.0, 1e-3]\n",
        "[vehicle]\nmass = 1.0\nwingspan = 2.0\n",
        "[vehicle]\nthrust_max = 0.5\n",
        "mass = 1.0\n",
        "[vehicle\n",
        '[vehicle]\nmass = "heavy"\n',
    ]
    for text in bad:
        path.write_text(text)
        with pytest.raises(MetacalError) as err:
            QuadParams.load_toml(path)
        assert "\n" not in str(err.value)
    with pytest.raises(MetacalError):
        QuadParams.load_toml(tmp_path / "missing.toml")
    with pytest.raises(MetacalError):
        preset("bumblebee")


@pytest.mark.parametrize("kw, fragment", [
    ({"drag": (float("nan"), 0.0, 0.0)}, "drag must be finite"),
    ({"drag": (float("inf"), 0.0, 0.0)}, "drag must be finite"),
    ({"inertia": "abc"}, "inertia must be 3 numbers"),
    ({"inertia": [[1e-3, 2e-3], [3e-3]]}, "inertia must be 3 numbers"),
    ({"drag": (0.1, 0.2)}, "drag must have 3 entries"),
])
def test_vehicle_vectors_are_validated(kw, fragment):
    from metacal import MetacalError
    from metacal.symbolic.params import QuadParams

    with pytest.raises(MetacalError, match=fragment):
        QuadParams(**kw)
