"""Independent numpy/scipy reference for the concentric tube robot model of
/work/shared/MODEL.md (Lock et al., quasistatic CTR model with external loads).

Used by the test suite and scripts/design_study.py to check the CasADi implementation, and
by scripts/bench_fk.py as the scipy baseline it times (at rtol 1e-8, without the shape):
it imports nothing from the rest of ``ctr_casadi`` (`to_reference` and `reference_kwargs`
read a `Robot` and `Loads` by their attributes).  Conventions (MODEL.md, "Units and frames" and "Equations"):
  * base frame = world frame, p(0) = 0, R(0) = I, p' = R e3, R' = R [u]x;
  * R is the Bishop frame F0 (u0z = 0), tube i's material frame is R Rz(theta_i);
  * n, m are the internal force/moment in the BASE frame: n' = -f, m' = -p' x n - l;
  * a point force P at s_k: n(s_k^-) = n(s_k^+) + P;
  * tip: n(L) = F_tip, m(L) = M_tip; free ends: u_iz(d_i) = 0 for every tube but the last.
A tube is a list of sections (proximal -> distal), dicts with length, ux, uy, kxy, kz.
"""
import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import root
from scipy.special import ellipj

_E3 = np.array([0.0, 0.0, 1.0])


def hat(v):
    """Skew matrix: hat(a) @ b = a x b."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _cross(a, b):  # np.cross is slow for 3-vectors inside an ODE right-hand side
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _section_ends(tube, beta):
    """Arc-length positions (s) of the section boundaries of one tube, proximal end first."""
    return beta + np.concatenate([[0.0], np.cumsum([sec["length"] for sec in tube])])


def _section_at(tube, beta, s):
    """The section of `tube` containing s (s strictly inside a segment), or None if absent."""
    ends = _section_ends(tube, beta)
    if s < ends[0] or s >= ends[-1]:
        return None
    return tube[min(np.searchsorted(ends, s, side="right") - 1, len(tube) - 1)]


def _segments(tubes, beta, L, extra=()):
    """Breakpoints: every section boundary of every tube in (0, L] and the point-force
    positions (MODEL.md: integrate up to each jump, never across it)."""
    pts = [0.0, L] + [float(e) for t, b in zip(tubes, beta) for e in _section_ends(t, b)
                      if 0.0 < e <= L] + [float(x) for x in extra if 0.0 < x < L]
    pts = np.sort(np.asarray(pts))
    keep = np.concatenate([[True], np.diff(pts) > 1e-14 * max(1.0, L)])
    return pts[keep]


def _segment_data(tubes, beta, s_mid):
    """Stiffness / precurvature arrays of the tubes present at s_mid (beta_i <= s < d_i)."""
    idx, secs = [], []
    for i, (t, b) in enumerate(zip(tubes, beta)):
        sec = _section_at(t, b, s_mid)
        if sec is not None:
            idx.append(i)
            secs.append(sec)
    g = lambda k: np.array([float(sec[k]) for sec in secs])
    return dict(idx=np.array(idx, dtype=int), kxy=g("kxy"), kz=g("kz"), ux=g("ux"), uy=g("uy"))


def _u0xy(seg, theta, mb):
    """MODEL.md eq. 9: u0xy = (sum kxy)^-1 [mb_xy + sum Rz(theta_i) kxy_i uhat_i];
    also returns cos/sin(theta_i) and the tube curvatures u_i,xy = Rz(theta_i)^T u0xy (eq. 11)."""
    c, sn = np.cos(theta[seg["idx"]]), np.sin(theta[seg["idx"]])
    kxy, ux, uy = seg["kxy"], seg["ux"], seg["uy"]
    K = kxy.sum()
    u0x = (mb[0] + np.sum(kxy * (c * ux - sn * uy))) / K
    u0y = (mb[1] + np.sum(kxy * (sn * ux + c * uy))) / K
    return u0x, u0y, c * u0x + sn * u0y, -sn * u0x + c * u0y


def _integrate(rhs, y0, pts, jumps, n_slice, dense=False, rtol=1e-11, atol=1e-13):
    """Integrate segment by segment over pts; at a point force (s_k, P) apply
    n(s_k^+) = n(s_k^-) - P.  rhs(k) returns the right-hand side of segment k."""
    y = np.array(y0, dtype=float)
    s_out, y_out, sols = [pts[0]], [y.copy()], []
    for k in range(len(pts) - 1):
        a, b = pts[k], pts[k + 1]
        sol = solve_ivp(rhs(k), (a, b), y, method="DOP853", rtol=rtol, atol=atol, dense_output=dense)
        y = sol.y[:, -1].copy()
        sols.append((a, b, sol.sol))
        if dense:
            ss = np.linspace(a, b, 21)[1:]
            s_out.extend(ss)
            y_out.extend(sol.sol(ss).T)
        for sk, P in jumps:
            if abs(sk - b) <= 1e-14 * max(1.0, b):
                y[n_slice] -= P
    return y, np.array(s_out), np.array(y_out), sols


def _inv_kz_behind_base(tube, beta):
    """integral_{beta}^{0} ds / kz(s): the tube is straight behind the base and carries a
    constant torsional moment tau there (MODEL.md 'Actuation')."""
    ends = _section_ends(tube, beta)
    return sum(max(0.0, min(ends[j + 1], 0.0) - ends[j]) / float(sec["kz"]) for j, sec in enumerate(tube))


def solve_reference(tubes, alpha, beta, *, model="multi", tip_force=(0, 0, 0), tip_moment=(0, 0, 0),
                    dist_force=(0, 0, 0), dist_moment=(0, 0, 0), point_forces=(), guess=None,
                    rtol=1e-11, atol=1e-13, tol=1e-9, root_options=None, shape=True):
    """Shooting solution of the CTR boundary value problem (MODEL.md).

    model: "multi" (torsionally compliant), "rigid" (theta_i = alpha_i) or "single"
    (single-tube approximation built on the unloaded multi solution).  Loads are in the
    base frame; point_forces = [(s_k, (Px, Py, Pz)), ...].  Returns p_tip, R_tip,
    theta_base, theta_tip, converged, z (base unknowns: multi [tau_1..tau_n, mb_x, mb_y,
    n(0)], rigid/single [n(0), m(0)]), s, p (dense centreline), residual (scaled) and,
    for "multi", _u0_pieces (piecewise dense u0xy(s), used by "single").
    converged is False e.g. past a snap, where the straight-robot guess (or `guess`)
    does not lead to a solution branch.

    rtol, atol: DOP853's tolerances; tol: the largest scaled residual of a converged
    solution (above it after `root`'s hybr, Levenberg-Marquardt is tried); root_options:
    hybr's options (default xtol 1e-13 and a finite-difference step of 1e-12, for rtol
    1e-11); shape=False: no dense centreline (s, p hold the base only; no _u0_pieces), the
    cheaper solve a benchmark's baseline wants."""
    nt = len(tubes)
    alpha, beta = np.asarray(alpha, float), np.asarray(beta, float)
    F, M = np.asarray(tip_force, float), np.asarray(tip_moment, float)
    f, l = np.asarray(dist_force, float), np.asarray(dist_moment, float)
    jumps = [(float(sk), np.asarray(P, float)) for sk, P in point_forces]
    d = np.array([_section_ends(t, b)[-1] for t, b in zip(tubes, beta)])
    L = d[-1]  # MODEL.md: the robot's length is d_n (tubes telescope)
    assert np.all(beta <= 0) and np.all(d > 0) and np.all(d <= L + 1e-14), "bad actuation"
    pts = _segments(tubes, beta, L, [sk for sk, _ in jumps])
    segs = [_segment_data(tubes, beta, 0.5 * (pts[k] + pts[k + 1])) for k in range(len(pts) - 1)]

    # Characteristic force / moment, used to scale the residual (scale-aware convergence).
    Mc = max([abs(float(sec["kxy"])) * np.hypot(sec["ux"], sec["uy"]) for t in tubes for sec in t]
             + [sum(float(t[0]["kxy"]) for t in tubes) / L])
    Fc = max(Mc / L, np.linalg.norm(F), np.linalg.norm(f) * L, sum(np.linalg.norm(P) for _, P in jumps))
    Mc = max(Mc, Fc * L, np.linalg.norm(M), np.linalg.norm(l) * L)

    # Straight-robot guess for the base wrench: n(0) and m(0) if p(s) = s e3.
    n0g = F + f * L + sum((P for _, P in jumps), np.zeros(3))
    m0g = M + _cross(_E3, F * L + f * L ** 2 / 2 + sum((P * sk for sk, P in jumps), np.zeros(3))) + l * L

    if model == "single":
        # Sec. III: the unloaded multi-tube solution defines the rod's precurvature.
        free = solve_reference(tubes, alpha, beta, model="multi", rtol=rtol, atol=atol)
        usegs = free["_u0_pieces"]

    def rhs_factory(k):
        seg = segs[k]
        idx = seg["idx"]
        outer = idx.min()  # outermost tube present (tubes are listed outermost first)
        if model == "single":
            sm = 0.5 * (pts[k] + pts[k + 1])
            u0fun = next(fun for a, b, fun in usegs if a <= sm <= b)
            K0 = np.array([seg["kxy"].sum(), seg["kxy"].sum(), seg["kz"].sum()])

        def rhs(s, y):
            if model == "multi":
                th, tau, y = y[:nt], y[nt:2 * nt], y[2 * nt:]
            R, nn, m = y[3:12].reshape(3, 3), y[12:15], y[15:18]
            mb = R.T @ m
            dpre = []
            if model == "multi":
                u0x, u0y, uix, uiy = _u0xy(seg, th, mb)
                u = np.array([u0x, u0y, 0.0])
                dth, dtau = np.zeros(nt), np.zeros(nt)
                dtau[idx] = seg["kxy"] * (uix * seg["uy"] - uiy * seg["ux"])  # eq. 16
                dtau[outer] -= (R.T @ l)[2]  # body-z distributed moment: keeps sum tau = mb_z
                dth[idx] = tau[idx] / seg["kz"]  # theta_i' = u_iz = tau_i / kz_i
                dpre = [dth, dtau]
            elif model == "rigid":
                u0x, u0y, _, _ = _u0xy(seg, alpha, mb)
                u = np.array([u0x, u0y, 0.0])
            else:  # single: u = uhat0(s) + K0^-1 R^T m, 3 components (eq. 23-26)
                u = np.array([*u0fun(s), 0.0]) + mb / K0
            pz = R[:, 2]
            return np.concatenate(dpre + [pz, (R @ hat(u)).ravel(), -f, -_cross(pz, nn) - l])
        return rhs

    off = 2 * nt if model == "multi" else 0
    n_slice = slice(off + 12, off + 15)
    base = [np.zeros(3), np.eye(3).ravel()]
    kzint = np.array([_inv_kz_behind_base(t, b) for t, b in zip(tubes, beta)])

    def y0_of(z):
        if model == "multi":
            tau0 = z[:nt]
            th0 = alpha + tau0 * kzint  # theta_i(0) = alpha_i - beta_i u_iz(0) (MODEL.md)
            return np.concatenate([th0, tau0] + base + [z[nt + 2:nt + 5], [z[nt], z[nt + 1], tau0.sum()]])
        return np.concatenate(base + [z[:3], z[3:6]])

    def residual(z, dense=False):
        yL, s, Y, sols = _integrate(rhs_factory, y0_of(z), pts, jumps, n_slice, dense, rtol, atol)
        r = [(yL[n_slice] - F) / Fc, (yL[off + 15:off + 18] - M) / Mc]
        if model == "multi":  # free distal ends: tau_i(d_i) = 0 (frozen after d_i), i < n
            r.insert(0, yL[nt:2 * nt - 1] / Mc)
        return np.concatenate(r), (yL, s, Y, sols)

    if guess is not None:
        z0 = np.asarray(guess, float)
    elif model == "multi":
        tau0 = np.zeros(nt)
        tau0[-1] = m0g[2]
        z0 = np.concatenate([tau0, m0g[:2], n0g])
    else:
        z0 = np.concatenate([n0g, m0g])

    fun = lambda z: residual(z)[0]
    sol = root(fun, z0, method="hybr",
               options=dict(xtol=1e-13, eps=1e-12) if root_options is None else root_options)
    if np.max(np.abs(sol.fun)) >= tol:
        sol2 = root(fun, sol.x if np.all(np.isfinite(sol.x)) else z0, method="lm",
                    options=dict(xtol=1e-15, ftol=1e-15, eps=1e-12))
        if np.max(np.abs(sol2.fun)) < np.max(np.abs(sol.fun)):
            sol = sol2
    r, (yL, s, Y, sols) = residual(sol.x, dense=shape)
    out = dict(p_tip=yL[off:off + 3].copy(), R_tip=yL[off + 3:off + 12].reshape(3, 3).copy(),
               converged=bool(np.max(np.abs(r)) < tol), z=sol.x.copy(), residual=r,
               s=s, p=Y[:, off:off + 3].copy())
    if model == "multi":
        out["theta_base"], out["theta_tip"] = Y[0, :nt].copy(), yL[:nt].copy()
        if not shape:
            return out

        def u0_piece(k, dsol):  # u0xy(s) from the dense solution of segment k
            def u0(s):
                y = dsol(s)
                mb = y[2 * nt + 3:2 * nt + 12].reshape(3, 3).T @ y[2 * nt + 15:2 * nt + 18]
                return np.array(_u0xy(segs[k], y[:nt], mb)[:2])
            return u0
        out["_u0_pieces"] = [(a, b, u0_piece(k, ds)) for k, (a, b, ds) in enumerate(sols)]
    elif model == "rigid":
        out["theta_base"], out["theta_tip"] = alpha.copy(), alpha.copy()
    else:
        out["theta_base"], out["theta_tip"] = free["theta_base"], free["theta_tip"]
        out["converged"] = out["converged"] and free["converged"]
    return out


def pendulum_psi0(psi_L, L, c):
    """psi(0) of the BVP psi'' = c sin(psi), psi'(L) = 0, psi(L) = psi_L (MODEL.md: two
    equal-length fully curved tubes, beta = 0, psi = theta_2 - theta_1).

    Closed form (the OCR'd paper's, checked):
        psi(0) = 2 arccos[ cos(psi_L/2) cd(L sqrt(c) | m = cos^2(psi_L/2)) ],  cd = cn/dn.
    Derivation: phi = psi - pi obeys the pendulum phi'' = -c sin(phi) with turning point
    phi(L) = psi_L - pi, so sin(phi/2) = sin(phi_L/2) cd(sqrt(c)(L - s) | sin^2(phi_L/2)),
    and sin(phi/2) = -cos(psi/2).  arccos returns psi(0)/2 in [0, pi], so the formula as
    printed is right (no sign / 2 pi - ... fix needed) for psi_L in [0, 2 pi]: there the
    solution librates about pi and stays inside [0, 2 pi].  For other psi_L we use the
    symmetries of the ODE (psi -> psi + 2 pi k): psi_L = 2 pi k + r, r in [0, 2 pi), gives
    psi(0) = 2 pi k + formula(r); this also reproduces the odd symmetry psi_L -> -psi_L.
    Verified in tests/test_reference_scipy.py against solve_ivp (DOP853, rtol 1e-12)
    integrating backwards from (psi_L, 0) for psi_L in (-2 pi, 4 pi) and L sqrt(c) up to 3
    (beyond the snapping limit pi/2): agreement to ~1e-9 rad.
    """
    k = np.floor(psi_L / (2 * np.pi))
    r = psi_L - 2 * np.pi * k
    mpar = np.cos(r / 2) ** 2
    _, cn, dn, _ = ellipj(L * np.sqrt(c), mpar)
    arg = np.clip(np.cos(r / 2) * cn / dn, -1.0, 1.0)
    return 2 * np.pi * k + 2 * np.arccos(arg)


def to_reference(robot):
    """A `ctr_casadi.Robot` in this module's plain format (per tube, its sections as dicts)."""
    return [[{"length": s.length, "ux": s.curvature[0], "uy": s.curvature[1],
              "kxy": s.bending_stiffness, "kz": s.torsional_stiffness} for s in t.sections]
            for t in robot.tubes]


def reference_kwargs(loads):
    """`solve_reference` keyword arguments of a `ctr_casadi.Loads`."""
    return dict(tip_force=loads.tip_force, tip_moment=loads.tip_moment,
                dist_force=loads.distributed_force, dist_moment=loads.distributed_moment,
                point_forces=[(p.s, p.force) for p in loads.point_forces])
