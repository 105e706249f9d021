"""care / dare / dlyap against scipy, gradients against finite differences, vmap, flags, float32.

Compile budget: every accuracy test pads its systems into one n=24, m=6 shape (decoupled stable padding
with a known solution block), so each solver is compiled once per dtype and all systems run in one
vmapped call.
"""

import numpy as np
import pytest
import scipy.linalg as sl
import scipy.signal

import mcdesign  # noqa: F401  (enables x64)
import jax
import jax.numpy as jnp

from mcdesign.control import care, dare, dlyap

from .conditioning import EPS64, care_condition, dare_condition, eigenvalue_conditions, stein_condition

NP, MP = 24, 6  # padded shapes
N_RANDOM = 210

# 7-state reduced Monospinner A_c (states vz, phi, theta, p, q, r, delta_f of eq. 56): eigenvalues
# +-25.65i, 0, -0.86+-20.0i, -1.58, -13.33 -- an open loop with eigenvalues on the imaginary axis.
A_MONO = np.array(
    [
        [0, 0, 0, -0.11, 0, 0, 4.63],
        [0, 0, 25.65, 1, 0, 0, 0],
        [0, -25.65, 0, 0, 1, 0, 0],
        [0, 0, 0, -3.41, -16.64, 1.48, -8.95],
        [0, 0, 0, 19.89, 0.64, 10.94, -66.19],
        [0, 0, 0, 0.04, -6.78, -0.53, 3.22],
        [0, 0, 0, 0, 0, 0, -13.33],
    ]
)
B_MONO = np.array([[0, 0, 0, 0, 0, 0, 13.33]]).T


def zoh(A, B, dt):
    """Zero-order-hold discretization (scipy's, the independent reference)."""
    return scipy.signal.cont2discrete((A, B, np.eye(len(A)), 0), dt, method="zoh")[:2]


# ---------------------------------------------------------------------------------------------------------
# system generators (numpy, seeded)
# ---------------------------------------------------------------------------------------------------------


def _spd(rng, k, floor):
    W = rng.standard_normal((k, k))
    return W @ W.T / k + floor * np.eye(k)


def _weights(rng, n, m):
    if rng.random() < 0.5:
        Q = _spd(rng, n, 1e-2)
    else:  # rank-deficient Q = C^T C (generic C keeps (Q, A) detectable)
        C = rng.standard_normal((int(rng.integers(1, n + 1)), n))
        Q = C.T @ C
    return Q, _spd(rng, m, 0.1)


def random_discrete(rng, n, m):
    A = rng.standard_normal((n, n))
    A *= rng.uniform(0.3, 1.3) / max(abs(np.linalg.eigvals(A)))
    return (A, rng.standard_normal((n, m))) + _weights(rng, n, m)


def random_continuous(rng, n, m):
    A = rng.standard_normal((n, n)) / np.sqrt(n) + rng.uniform(-1.0, 0.7) * np.eye(n)
    return (A, rng.standard_normal((n, m))) + _weights(rng, n, m)


def ill_discrete():
    """Near/on-unit-circle poles, badly scaled weights, nearly unobservable modes, 1 kHz slow poles."""
    rng = np.random.default_rng(7)
    out = []
    rot = lambda r, th: r * np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])  # noqa: E731
    # eigenvalues exactly on the unit circle (1, e^{+-i 0.0256}) and at 0.9995 / 1.0005, stabilizable
    A = sl.block_diag(rot(1.0, 0.0256), [[1.0]], rot(0.9995, 0.3), [[1.0005]])
    B = rng.standard_normal((6, 2))
    out.append((A, B, np.eye(6), np.eye(2)))
    # Monospinner motor-augmented system at 1 kHz (eigenvalues on the unit circle), Q/R mildly scaled
    Ad, Bd = zoh(A_MONO, B_MONO, 1e-3)
    out.append((Ad, Bd, np.diag([1, 10, 10, 1, 1, 1, 0.1]), np.array([[1.0]])))
    out.append((Ad, Bd, np.eye(7), np.array([[1e-4]])))
    # badly scaled Q and R
    for n, m in [(8, 2), (16, 3)]:
        A, B, _, _ = random_discrete(rng, n, m)
        Q = np.diag(np.logspace(-6, 6, n))
        R = np.diag(np.logspace(-4, 4, m))
        out.append((A, B, Q, R))
    # nearly unobservable unstable mode: weight 1e-8 on a mode with eigenvalue 1.2
    n = 6
    T = rng.standard_normal((n, n))
    A = T @ np.diag([1.2, 0.9, 0.5, -0.3, 0.1, 0.7]) @ np.linalg.inv(T)
    Ti = np.linalg.inv(T)
    Q = Ti.T @ np.diag([1e-8, 1, 1, 1, 1, 1]) @ Ti
    out.append((A, rng.standard_normal((n, 1)), Q, np.eye(1)))
    # 1 kHz discretization of slow random poles: closed loop rho ~ 0.9995+
    for n, m in ((12, 1), (24, 3)):
        Ac = rng.standard_normal((n, n)) / np.sqrt(n) * 0.5 - 0.3 * np.eye(n)
        Ad, Bd = zoh(Ac, rng.standard_normal((n, m)), 1e-3)
        out.append((Ad, Bd, np.eye(n) * 1e-3, np.eye(m)))
    return out


def ill_continuous():
    rng = np.random.default_rng(8)
    out = []
    # Monospinner A_c (+-25.65i, 0 open loop), several weightings
    out.append((A_MONO, B_MONO, np.eye(7), np.eye(1)))
    out.append((A_MONO, B_MONO, np.diag([1, 100, 100, 1, 1, 1, 0.01]), np.array([[1e-3]])))
    # pure imaginary-axis open loop: oscillators + integrator, with a generic B
    A = sl.block_diag([[0, 25.6], [-25.6, 0]], [[0.0]], [[0, 3.0], [-3.0, 0]])
    out.append((A, rng.standard_normal((5, 2)), np.eye(5), np.eye(2)))
    # badly scaled Q/R
    for n, m in [(8, 2), (16, 3)]:
        A, B, _, _ = random_continuous(rng, n, m)
        out.append((A, B, np.diag(np.logspace(-6, 6, n)), np.diag(np.logspace(-4, 4, m))))
    # stiff: eigenvalues from -1e-3 to -1e3, single input
    n = 10
    T = rng.standard_normal((n, n))
    A = T @ np.diag(-np.logspace(-3, 3, n)) @ np.linalg.inv(T)
    out.append((A, rng.standard_normal((n, 1)), np.eye(n), np.eye(1)))
    # nearly unobservable unstable mode
    n = 6
    T = rng.standard_normal((n, n))
    Ti = np.linalg.inv(T)
    A = T @ np.diag([0.5, -1, -2, -0.3, -4, 0.2]) @ Ti
    Q = Ti.T @ np.diag([1e-5, 1, 1, 1, 1, 1]) @ Ti
    out.append((A, rng.standard_normal((n, 1)), Q, np.eye(1)))
    return out


BATCH = 256  # every solver call is padded to (BATCH, NP, ...) so each solver compiles once per dtype


def pad(systems, kind):
    """Embed (A, B, Q, R[, S]) of size (n, m) into (NP, MP) with a decoupled, trivially solvable padding
    (A = 0 resp. -I, Q = I, zero B/S rows and columns, R = I), and the batch into BATCH lanes."""
    assert len(systems) <= BATCH
    a_pad = -1.0 if kind == "c" else 0.0
    As = np.broadcast_to(a_pad * np.eye(NP), (BATCH, NP, NP)).copy()
    Bs = np.zeros((BATCH, NP, MP))
    Qs = np.broadcast_to(np.eye(NP), (BATCH, NP, NP)).copy()
    Rs = np.broadcast_to(np.eye(MP), (BATCH, MP, MP)).copy()
    Ss = np.zeros((BATCH, NP, MP))
    ns = []
    for i, sys_ in enumerate(systems):
        A, B, Q, R = sys_[:4]
        n, m = B.shape
        As[i, :n, :n], Bs[i, :n, :m], Qs[i, :n, :n], Rs[i, :m, :m] = A, B, Q, R
        if len(sys_) > 4:
            Ss[i, :n, :m] = sys_[4]
        ns.append(n)
    return As, Bs, Qs, Rs, Ss, ns


def rel(X, Y):
    return np.linalg.norm(X - Y) / np.linalg.norm(Y)


# ---------------------------------------------------------------------------------------------------------
# one vmapped, jitted call per solver and dtype
# ---------------------------------------------------------------------------------------------------------

_care_j = jax.jit(lambda A, B, Q, R, S: care(A, B, Q, R, S, return_info=True))
_dare_j = jax.jit(lambda A, B, Q, R, S: dare(A, B, Q, R, S, return_info=True))
_dlyap_j = jax.jit(lambda A, Q: dlyap(A, Q, return_info=True))


def solve_padded(kind, systems, dtype=jnp.float64):
    """Solve a list of (A, B, Q, R[, S]) with one padded batched call; returns per-system X, L, G, info."""
    A, B, Q, R, S, ns = pad(systems, kind)
    f = _dare_j if kind == "d" else _care_j
    X, L, G, info = f(*(jnp.asarray(x, dtype) for x in (A, B, Q, R, S)))
    X, L, G = np.asarray(X, np.float64), np.asarray(L), np.asarray(G, np.float64)
    ms = [s[1].shape[1] for s in systems]
    out = []
    for i, (n, m) in enumerate(zip(ns, ms)):
        out.append((X[i, :n, :n], L[i], G[i, :m, :n], bool(info.converged[i]), float(info.residual[i]),
                    int(info.iterations[i])))
    return out


def _sizes(rng):
    n = int(rng.integers(2, NP + 1))
    return n, int(rng.integers(1, min(n, MP) + 1))


def _draw(rng, gen, solve, count):
    """Random systems that scipy solves (a Gaussian draw is occasionally numerically unstabilizable)."""
    out = []
    while len(out) < count:
        s = gen(rng, *_sizes(rng))
        try:
            X = solve(*s)
        except (np.linalg.LinAlgError, ValueError):
            continue
        # skip the few hopelessly conditioned draws (e.g. n=22 with 12 unstable modes and one input gives
        # ||X|| ~ 1e13..1e16, where no solver, scipy's included, is accurate; ours flags them unconverged)
        if np.isfinite(X).all() and np.linalg.norm(X) <= 1e8:
            out.append(s)
    return out


@pytest.fixture(scope="module")
def riccati_sets():
    rng = np.random.default_rng(2024)
    disc = _draw(rng, random_discrete, sl.solve_discrete_are, N_RANDOM)
    cont = _draw(rng, random_continuous, sl.solve_continuous_are, N_RANDOM)
    return {"d": (disc, ill_discrete()), "c": (cont, ill_continuous())}


def _newton_refine(kind, A, B, Q, R, X):
    """One Newton step in numpy/scipy (Hewer resp. Kleinman) on scipy's solution."""
    if kind == "d":
        G = np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A)
        Acl = A - B @ G
        F = A.T @ X @ A - X - A.T @ X @ B @ G + Q
        D = sl.solve_discrete_lyapunov(Acl.T, F)
    else:
        G = np.linalg.solve(R, B.T @ X)
        Acl = A - B @ G
        F = A.T @ X + X @ A - X @ B @ G + Q
        D = sl.solve_continuous_lyapunov(Acl.T, -F)
    X = X + D
    return 0.5 * (X + X.T)


def _reference(kind, systems):
    """scipy's Schur-method solution, refined by one numpy Newton step (scipy's own relative residual is up
    to ~1e-10 on the ill-conditioned cases, which would otherwise dominate a 1e-9 comparison)."""
    solve = sl.solve_discrete_are if kind == "d" else sl.solve_continuous_are
    return [_newton_refine(kind, *s, solve(*s)) for s in systems]


def _errors(kind, systems, dtype):
    res = solve_padded(kind, systems, dtype)
    refs = _reference(kind, systems)
    conv = np.array([r[3] for r in res])
    errs = np.array([rel(r[0], Xr) if r[3] else np.nan for r, Xr in zip(res, refs)])
    return errs, conv, np.array([r[4] for r in res]), res


#: c of the tolerance ``c * kappa * eps`` (conditioning.py): the first-order bound holds with c ~ 1 for one
#: backward-stable solve; c = 30 covers both the solver's and the reference's rounding and the power-iteration
#: estimate of ||Omega^-1|| from below. A wrong solution (a wrong sign, a missing term, an unconverged iteration)
#: is off by 1e-3 and more, far above every c * kappa * eps of these sets (at most 1e-8; capped there).
RICCATI_C = 30.0
RICCATI_TOL_CAP = 1e-8


@pytest.mark.numerics
@pytest.mark.parametrize("kind", ["d", "c"])
def test_riccati_vs_scipy_float64(riccati_sets, kind):
    """Each X within ``c * kappa * eps`` of scipy's refined solution, kappa the condition of the equation at
    that system's solution (:mod:`tests.control.conditioning`), so the bound follows the problem's
    conditioning and not the rounding of one CPU's instruction set."""
    rand, ill = riccati_sets[kind]
    systems = rand + ill
    errs, conv, resid, res = _errors(kind, systems, jnp.float64)
    cond = care_condition if kind == "c" else dare_condition
    refs = _reference(kind, systems)
    kappa = np.array([cond(*s[:4], Xr) for s, Xr in zip(systems, refs)])
    tol = np.minimum(RICCATI_C * kappa * EPS64, RICCATI_TOL_CAP)
    ratio = errs / (kappa * EPS64)
    name = "dare" if kind == "d" else "care"
    print(f"\n{name} float64: {len(rand)} random (n=2..24) + {len(ill)} ill-conditioned: max rel err "
          f"{np.nanmax(errs):.1e} (random {np.nanmax(errs[:len(rand)]):.1e}, ill {np.nanmax(errs[len(rand):]):.1e}), "
          f"kappa {kappa.min():.1e}..{kappa.max():.1e}, max err / (kappa eps) {np.nanmax(ratio):.2f}, "
          f"max rel residual {resid.max():.1e}, iterations used <= {max(r[5] for r in res)}")
    assert conv.all(), np.nonzero(~conv)
    worst = int(np.nanargmax(errs / tol))
    assert np.all(errs <= tol), (worst, errs[worst], kappa[worst], tol[worst])
    # closed-loop eigenvalues are stable and consistent with the gain: eig(A - B G) by LAPACK here and the
    # solver's own, each backward stable, differ by about cond_i * ||A - B G|| * eps (eigenvalue condition)
    for (A, B, *_), (X, L, G, *_r) in zip(rand[:20] + ill, res[:20] + res[len(rand):]):
        Acl = A - B @ G
        ev, ev_cond = eigenvalue_conditions(Acl)  # the padded L also holds the padding's eigenvalues
        ev_tol = np.minimum(RICCATI_C * ev_cond * np.linalg.norm(Acl) * EPS64, RICCATI_TOL_CAP * (1 + np.abs(ev)))
        assert np.all(np.min(np.abs(ev[:, None] - L[None, :]), axis=1) <= ev_tol)
        assert (np.abs(L) < 1).all() if kind == "d" else (L.real < 0).all()


@pytest.mark.parametrize("kind", ["d", "c"])
def test_riccati_vs_scipy_float32(riccati_sets, kind):
    rand, ill = riccati_sets[kind]
    errs, conv, resid, res = _errors(kind, rand + ill, jnp.float32)
    e = errs[conv]
    name = "dare" if kind == "d" else "care"
    print(f"\n{name} float32: converged {conv[:len(rand)].mean():.3f} random / {conv[len(rand):].mean():.2f} ill; "
          f"rel err median {np.median(e):.1e}, p95 {np.percentile(e, 95):.1e}, max {e.max():.1e}")
    # float32 CARE flags ~10% of the random set as unconverged (Cayley step + residual test in float32);
    # it never returns a wrong X for them (checked below)
    assert conv[: len(rand)].mean() >= (0.95 if kind == "d" else 0.85)
    assert np.median(e) < 1e-4
    assert np.percentile(e, 95) < 1e-2
    assert e.max() < 0.1  # a lane flagged as converged is never grossly wrong
    assert all(np.isnan(r[0]).all() for r, c in zip(res, conv) if not c)  # never a silently wrong X
    # dtype follows the input (cached compile of the same padded shapes)
    A, B, Q, R, S, _ = pad(rand[:1], kind)
    X, L, G, info = (_dare_j if kind == "d" else _care_j)(*(jnp.asarray(x, jnp.float32) for x in (A, B, Q, R, S)))
    assert X.dtype == jnp.float32 and G.dtype == jnp.float32 and L.dtype == jnp.complex64
    assert info.residual.dtype == jnp.float32


def _random_dlyap(rng, count):
    out = []
    for _ in range(count):
        n = int(rng.integers(2, NP + 1))
        A = rng.standard_normal((n, n))
        A *= rng.choice([rng.uniform(0.1, 0.99), 0.9995, 0.99999]) / max(abs(np.linalg.eigvals(A)))
        out.append((A, _spd(rng, n, 1e-3)))
    return out


def _pad_dlyap(systems):
    As = np.zeros((BATCH, NP, NP))
    Qs = np.broadcast_to(np.eye(NP), (BATCH, NP, NP)).copy()
    ns = []
    for i, (A, Q) in enumerate(systems):
        n = A.shape[0]
        As[i, :n, :n], Qs[i, :n, :n] = A, Q
        ns.append(n)
    return As, Qs, ns


def solve_dlyap_padded(systems, dtype=jnp.float64):
    A, Q, ns = _pad_dlyap(systems)
    X, info = _dlyap_j(jnp.asarray(A, dtype), jnp.asarray(Q, dtype))
    X = np.asarray(X, np.float64)
    return [X[i, :n, :n] for i, n in enumerate(ns)], np.asarray(info.converged)[: len(ns)]


def _dlyap_reference(A, Q):
    """scipy's solution plus one residual-correction solve (scipy alone is ~1e-9 off at rho = 0.99999)."""
    X = sl.solve_discrete_lyapunov(A, Q)
    return X + sl.solve_discrete_lyapunov(A, A @ X @ A.T - X + Q)


@pytest.mark.parametrize("dtype", [pytest.param(jnp.float64, id="float64", marks=pytest.mark.numerics),
                                   pytest.param(jnp.float32, id="float32")])
def test_dlyap_vs_scipy(dtype):
    rng = np.random.default_rng(5)
    systems = _random_dlyap(rng, N_RANDOM)
    # ill: 1 kHz discretization of slow poles (rho ~0.9995), non-normal, badly scaled Q
    Ad, _ = zoh(rng.standard_normal((24, 24)) * 0.1 - 0.5 * np.eye(24), np.zeros((24, 1)), 1e-3)
    systems.append((Ad, np.eye(24)))
    systems.append((0.999 * np.eye(8) + np.diag(np.ones(7), 1) * 0.05, np.eye(8)))
    systems.append((0.5 * rng.standard_normal((10, 10)) / np.sqrt(10), np.diag(np.logspace(-8, 8, 10))))
    Xs, conv = solve_dlyap_padded(systems, dtype)
    errs = np.array([rel(X, _dlyap_reference(*s)) for X, s in zip(Xs, systems)])
    print(f"\ndlyap {np.dtype(dtype).name}: {len(systems)} systems (rho up to 0.99999), converged {conv.mean():.3f}, "
          f"rel err median {np.nanmedian(errs):.1e}, max {np.nanmax(errs):.1e}")
    if dtype == jnp.float64:
        assert conv.all()
        # c * kappa * eps with kappa the Stein equation's condition at each system (as for the Riccati test)
        kappa = np.array([stein_condition(A, Q, _dlyap_reference(A, Q)) for A, Q in systems])
        tol = np.minimum(RICCATI_C * kappa * EPS64, RICCATI_TOL_CAP)
        print(f"dlyap kappa {kappa.min():.1e}..{kappa.max():.1e}, max err / (kappa eps) "
              f"{np.max(errs / (kappa * EPS64)):.2f}")
        worst = int(np.argmax(errs / tol))
        assert np.all(errs <= tol), (worst, errs[worst], kappa[worst], tol[worst])
    else:
        assert conv.mean() >= 0.9
        assert np.median(errs[conv]) < 1e-4
        assert all(np.isnan(X).all() for X, c in zip(Xs, conv) if not c)


# ---------------------------------------------------------------------------------------------------------
# gradients: implicit differentiation vs central differences (float64), under vmap
# ---------------------------------------------------------------------------------------------------------


def _trace_x(solver):
    return lambda A, B, Q, R, S: jnp.trace(solver(A, B, Q, R, S)[0])


_grad_j = {k: jax.jit(jax.vmap(jax.grad(_trace_x(f), argnums=(0, 1, 2, 3, 4)))) for k, f in (("c", care), ("d", dare))}


def _fd_systems(kind):
    rng = np.random.default_rng(11)
    if kind == "d":
        A, B, Q, R = random_discrete(rng, 5, 2)
        Am, Bm = zoh(A_MONO, B_MONO, 1e-3)
    else:
        A, B, Q, R = random_continuous(rng, 5, 2)
        Am, Bm = A_MONO, B_MONO
    return [
        (A, B, Q, R, 0.05 * rng.standard_normal((5, 2))),
        (A, B, Q, R, np.zeros((5, 2))),
        (Am, Bm, np.diag([1.0, 10, 10, 1, 1, 1, 0.1]), np.eye(1), 0.01 * rng.standard_normal((7, 1))),
    ]


def _richardson_fd(values, h):
    """values = f(x+h), f(x-h), f(x+h/2), f(x-h/2) -> O(h^4) central difference."""
    d1 = (values[0] - values[1]) / (2 * h)
    d2 = (values[2] - values[3]) / h
    return (4 * d2 - d1) / 3


@pytest.mark.parametrize("kind", ["c", "d"], ids=["care", "dare"])
def test_grad_riccati_fd(kind):
    """jax.grad of trace(X) w.r.t. A, B, Q, R, S (vmapped over 3 systems, one with the imaginary-axis
    Monospinner A_c) vs Richardson-extrapolated central differences of the solver itself."""
    systems = _fd_systems(kind)
    A, B, Q, R, S, ns = pad(systems, kind)
    grads = [np.asarray(g) for g in _grad_j[kind](A, B, Q, R, S)]
    rng = np.random.default_rng(3)
    pert, picks = [], []
    for i, sys_ in enumerate(systems):
        for k in range(5):
            for _ in range(4):
                idx = tuple(int(rng.integers(0, d)) for d in sys_[k].shape)
                # A, B: small steps (a 1 kHz model is sensitive); weights: larger steps so that the solver's
                # ~1e-13 relative error stays far below the difference quotient's resolution
                h = (1e-5 if k <= 1 else 1e-3) * max(1.0, abs(sys_[k][idx]))
                picks.append((i, k, idx, h))
                for step in (h, -h, h / 2, -h / 2):
                    p = [np.array(x) for x in sys_]
                    p[k][idx] += step
                    pert.append(tuple(p))
    traces = [np.trace(r[0]) for r in solve_padded(kind, pert)]
    worst = 0.0
    for j, (i, k, idx, h) in enumerate(picks):
        fd = _richardson_fd(traces[4 * j: 4 * j + 4], h)
        g = grads[k][i][idx]
        scale = max(abs(fd), 1e-6 * np.abs(grads[k][i]).max(), 1e-10)
        worst = max(worst, abs(g - fd) / scale)
        assert abs(g - fd) <= 1e-6 * scale, (i, k, idx, g, fd)
    print(f"\n{kind}are grad vs FD: worst relative mismatch {worst:.1e} over {len(picks)} entries")


def test_grad_dlyap_fd_and_jacfwd():
    rng = np.random.default_rng(13)
    A = rng.standard_normal((6, 6))
    A *= 0.95 / max(abs(np.linalg.eigvals(A)))
    Q = _spd(rng, 6, 0.1)
    W = _spd(rng, 6, 0.1)
    f = lambda A, Q: jnp.sum(dlyap(A, Q) * W)  # noqa: E731
    g = jax.jit(jax.grad(f, argnums=(0, 1)))(A, Q)
    jf = jax.jit(jax.jacfwd(f, argnums=(0, 1)))(A, Q)
    np.testing.assert_allclose(jf[0], g[0], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(jf[1], g[1], rtol=1e-10, atol=1e-12)
    pert, picks = [], []
    for k in range(2):
        for _ in range(6):
            idx = tuple(int(rng.integers(0, 6)) for _ in range(2))
            h = 1e-5
            picks.append((k, idx, h))
            for step in (h, -h, h / 2, -h / 2):
                p = [A.copy(), Q.copy()]
                p[k][idx] += step
                pert.append(tuple(p))
    Xs, _ = solve_dlyap_padded(pert)
    vals = [np.sum(X * W) for X in Xs]
    for j, (k, idx, h) in enumerate(picks):
        fd = _richardson_fd(vals[4 * j: 4 * j + 4], h)
        assert abs(g[k][idx] - fd) <= 1e-6 * max(abs(fd), 1e-6), (k, idx, g[k][idx], fd)


def test_dlyap_stein_sylvester_form():
    """``dlyap(A, Q, B=B)`` solves A X B^T - X + Q = 0 (A 4 x 4, B 3 x 3, Q 4 x 3) as the Kronecker system
    (I - B (x) A) vec X = vec Q does (numpy), and its jacfwd equals its grad (the implicit tangent)."""
    rng = np.random.default_rng(21)
    A = rng.standard_normal((4, 4))
    A *= 0.9 / max(abs(np.linalg.eigvals(A)))
    B = rng.standard_normal((3, 3))
    B *= 0.97 / max(abs(np.linalg.eigvals(B)))
    Q = rng.standard_normal((4, 3))
    vec = np.linalg.solve(np.eye(12) - np.kron(B, A), Q.reshape(-1, order="F"))
    X, info = jax.jit(lambda A, Q, B: dlyap(A, Q, B=B, return_info=True))(A, Q, B)
    assert bool(info.converged)
    np.testing.assert_allclose(X, vec.reshape((4, 3), order="F"), rtol=1e-12, atol=1e-14)
    W = rng.standard_normal((4, 3))
    f = lambda A, Q, B: jnp.sum(dlyap(A, Q, B=B) * W)  # noqa: E731
    g = jax.jit(jax.grad(f, argnums=(0, 1, 2)))(A, Q, B)
    jf = jax.jit(jax.jacfwd(f, argnums=(0, 1, 2)))(A, Q, B)
    for a, b in zip(jf, g):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12)
    # d/dB_ij of the Kronecker solution by central differences (the solve is exact to rounding)
    h = 1e-6
    for idx in [(0, 0), (1, 2), (2, 1)]:
        vals = []
        for step in (h, -h):
            Bp = B.copy()
            Bp[idx] += step
            Xp = np.linalg.solve(np.eye(12) - np.kron(Bp, A), Q.reshape(-1, order="F")).reshape((4, 3), order="F")
            vals.append(np.sum(Xp * W))
        fd = (vals[0] - vals[1]) / (2 * h)
        assert abs(g[2][idx] - fd) <= 1e-7 * max(1.0, abs(fd)), (idx, g[2][idx], fd)


def test_doubling_lane_is_frozen_at_its_own_step_count():
    """A batch runs until its slowest lane has converged; a fast lane stops at its own step count and gives
    what it gives alone (rho = 0.5 needs about 6 doubling steps, rho = 0.9999 about 19)."""
    rng = np.random.default_rng(22)
    A = np.stack([np.diag([0.5, 0.4, -0.3]), np.diag([0.9999, 0.2, 0.1])]) + 1e-3 * rng.standard_normal((2, 3, 3))
    Q = np.eye(3)
    solve = jax.jit(lambda A, Q: dlyap(A, Q, return_info=True))
    Xb, ib = solve(A, Q)
    Xf, i_f = solve(A[0], Q)
    assert int(ib.iterations[0]) == int(i_f.iterations) < int(ib.iterations[1]) <= 30
    np.testing.assert_allclose(Xb[0], Xf, rtol=1e-14, atol=0)
    for k in range(2):
        np.testing.assert_allclose(Xb[k], sl.solve_discrete_lyapunov(A[k], Q), rtol=1e-9)


def test_jacfwd_dare_matches_grad():
    sys_ = _fd_systems("d")[0]
    A, B, Q, R, S = (jnp.asarray(x) for x in sys_)
    jf = jax.jit(jax.jacfwd(lambda A, Q: jnp.trace(dare(A, B, Q, R, S)[0]), argnums=(0, 1)))(A, Q)
    Ap, Bp, Qp, Rp, Sp, _ = pad([sys_], "d")
    g = _grad_j["d"](Ap, Bp, Qp, Rp, Sp)
    np.testing.assert_allclose(jf[0], g[0][0, :5, :5], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(jf[1], g[2][0, :5, :5], rtol=1e-9, atol=1e-12)


# ---------------------------------------------------------------------------------------------------------
# vmap == loop, broadcasting, flags
# ---------------------------------------------------------------------------------------------------------


def test_vmap_batch_equals_loop():
    rng = np.random.default_rng(15)
    systems = [random_discrete(rng, 4, 2) for _ in range(1000)]
    batched = []
    for c in range(0, 1000, BATCH):
        batched += solve_padded("d", systems[c: c + BATCH])
    assert all(r[3] for r in batched)
    single = jax.jit(lambda A, B, Q, R, S: dare(A, B, Q, R, S))  # one unbatched system
    for i in rng.choice(1000, 20, replace=False):
        A, B, Q, R, S, _ = pad([systems[i]], "d")
        Xi, Li, Gi = single(A[0], B[0], Q[0], R[0], S[0])
        np.testing.assert_allclose(batched[i][0], Xi[:4, :4], rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(batched[i][2], Gi[:2, :4], rtol=1e-12, atol=1e-13)
    # direct comparison of the batched output with per-system scipy on the same subset
    for i in range(0, 1000, 97):
        np.testing.assert_allclose(batched[i][0], sl.solve_discrete_are(*systems[i]), rtol=1e-10)


def test_leading_batch_axes_broadcast():
    rng = np.random.default_rng(16)
    A = rng.standard_normal((3, 4, 5, 5)) * 0.2
    Q = np.eye(5)
    X = dlyap(A, Q)
    assert X.shape == (3, 4, 5, 5)
    np.testing.assert_allclose(X[1, 2], sl.solve_discrete_lyapunov(A[1, 2], Q), rtol=1e-10)


def test_not_stabilizable_gives_nan_and_flag():
    Q2, R1 = np.eye(2), np.eye(1)
    b = np.array([[0.0], [1.0]])
    osc = np.array([[0, 25.65], [-25.65, 0]])
    bad_d = [
        (np.diag([1.5, 0.5]), b, Q2, R1),  # unstable mode not reached by B
        (np.diag([1.0, 0.5]), b, Q2, R1),  # uncontrollable mode on the unit circle
        (np.diag([1.0, 0.5]), np.eye(2), np.zeros((2, 2)), np.eye(2)),  # Q = 0: unit-circle mode undetectable
    ]
    bad_c = [
        (np.diag([0.5, -1.0]), b, Q2, R1),  # unstable mode not reached by B
        (np.array([[0.0, 2.0], [-2.0, 0.0]]), np.zeros((2, 1)), Q2, R1),  # B = 0, imaginary-axis modes
        # two identical undamped 25.65 rad/s oscillators driven by one input (like the 12-state Monospinner)
        (sl.block_diag(osc, osc), np.array([[0.0], [1.0], [0.0], [1.0]]), np.eye(4), R1),
    ]
    good_d = [(np.diag([0.9, 0.5]), b, Q2, R1)]
    good_c = [(np.diag([-0.5, -1.0]), b, Q2, R1)]
    for kind, bad, good in (("d", bad_d, good_d), ("c", bad_c, good_c)):
        res = solve_padded(kind, bad + good)
        for X, L, G, conv, *_ in res[: len(bad)]:
            assert not conv
            assert np.isnan(X).all() and np.isnan(G).all() and np.isnan(L).all()
        assert res[-1][3] and np.isfinite(res[-1][0]).all()
    # dlyap with an unstable / marginal A
    Xs, conv = solve_dlyap_padded([(np.diag([1.01, 0.2]), Q2), (np.diag([1.0, 0.2]), Q2), (np.diag([0.99, 0.2]), Q2)])
    assert list(conv) == [False, False, True]
    assert np.isnan(Xs[0]).all() and np.isnan(Xs[1]).all() and np.isfinite(Xs[2]).all()
    # without return_info: NaN-filled X (unbatched call of the public function)
    X = dlyap(np.diag([1.01, 0.2]), Q2)
    assert np.isnan(X).all()
