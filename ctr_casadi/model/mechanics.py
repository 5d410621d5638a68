"""The three mechanics models, stated once, symbolically (CasADi SX).

Notation of the field (PyElastica, Till et al.): ``p, R`` the centreline and its
frame, ``n, m`` internal force and moment carried in the base frame, ``u`` the
curvature, ``hat(u)`` the cross-product matrix. Paper equation numbers refer to
Lock et al. (seed paper); conventions follow MODEL.md.

Each model defines its state ``x``, its base unknowns ``z``, the initial state
``x(0) = initial(z, ...)``, the right-hand side on a segment, the condition at each
tube's distal end and the tip conditions. The discretisations (`discretisation.py`)
never look inside; they only call these.

A tube's section parameters on a segment are passed as ``sp[i] = (kxy, kz, ux, uy)``
or ``None`` when tube ``i`` has ended. Present tubes are contiguous (the inner ones).
"""

from __future__ import annotations

from dataclasses import dataclass

from ..description.errors import InputError
from .lazy_casadi import ca


def hat(v):
    return ca.vertcat(ca.horzcat(0, -v[2], v[1]), ca.horzcat(v[2], 0, -v[0]),
                      ca.horzcat(-v[1], v[0], 0))


def rod_derivatives(R, n, m, u, f, l):
    """Cosserat rod kinematics and statics in the base frame (paper eq. 17-18, MODEL.md):
    p' = R e3, R' = R hat(u), n' = -f, m' = -p' x n - l."""
    dp = R[:, 2]  # R e3
    dR = R @ hat(u)
    return dp, dR, -f, -ca.cross(dp, n) - l


def bishop_curvature(sp, theta, mb):
    """Eq. 9 (note the + sign of the moment term): u0xy = K^-1 [mb_xy + sum Rz(theta_i) kxy_i uhat_i]."""
    K = 0
    sx = mb[0]
    sy = mb[1]
    for i, s in enumerate(sp):
        if s is None:
            continue
        kxy, _, ux, uy = s
        c, si = ca.cos(theta[i]), ca.sin(theta[i])
        K = K + kxy
        sx = sx + kxy * (c * ux - si * uy)
        sy = sy + kxy * (si * ux + c * uy)
    return sx / K, sy / K


def torsion_rates(sp, theta, u0x, u0y, lbz):
    """Eq. 11 and 16 with tau_i = kz_i u_iz (continuous across stiffness jumps):
    tau_i' = kxy_i (u_ix uhat_iy - u_iy uhat_ix), u_i,xy = Rz(theta_i)^T u0xy. A body-z
    distributed moment ``lbz`` acts on the outermost tube present."""
    out = []
    outermost = next(i for i, s in enumerate(sp) if s is not None)
    for i, s in enumerate(sp):
        if s is None:
            out.append(0)
            continue
        kxy, _, ux, uy = s
        c, si = ca.cos(theta[i]), ca.sin(theta[i])
        uix = c * u0x + si * u0y
        uiy = -si * u0x + c * u0y
        rate = kxy * (uix * uy - uiy * ux)
        out.append(rate - lbz if i == outermost else rate)
    return out


def _split_rod(x, k):
    p = x[k:k + 3]
    R = ca.reshape(x[k + 3:k + 12], 3, 3)
    return p, R, x[k + 12:k + 15], x[k + 15:k + 18]


def _pack_rod(p, R, n, m):
    return ca.vertcat(p, ca.reshape(R, 9, 1), n, m)


def rz(theta):
    c, s = ca.cos(theta), ca.sin(theta)
    return ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))


def tip_pose(model, x, alpha):
    """The tip pose a solver reports (MODEL.md): ``p(L)`` and the material frame of the
    innermost tube, ``R_tip = R(L) Rz(theta_n(L))``, which turns with that tube."""
    p, R, _, _ = model.rod(x)
    return p, R @ rz(model.twist(x, alpha)[0][model.n - 1])


def _tip_conditions(model, x, alpha, loads):
    """Eq. 19-20 in the base frame: n(L) = F_tip, m(L) = M_tip (tip-frame parts rotated by
    the tip frame R_tip, `tip_pose`)."""
    _, R, n, m = model.rod(x)
    R_tip = tip_pose(model, x, alpha)[1]
    return ca.vertcat(n - loads["F"] - R_tip @ loads["Fb"], m - loads["M"] - R_tip @ loads["Mb"])


@dataclass(frozen=True)
class Multi:
    """The torsionally compliant multi-tube model under external loads (paper Sec. II).
    x = [theta (n), tau (n), p, R, n, m]; z = [tau(0) (n), mb_x(0), mb_y(0), n(0)]."""

    n: int
    name = "multi"

    @property
    def nx(self):
        return 2 * self.n + 18

    @property
    def nz(self):
        return self.n + 5

    def state_names(self):
        return ([f"theta_{i + 1}" for i in range(self.n)] + [f"tau_{i + 1}" for i in range(self.n)]
                + _ROD_NAMES)

    def initial(self, z, alpha, transmission):
        """Eq. 19: theta_i(0) = alpha_i + tau_i(0) * int_{beta_i}^0 ds / kz_i (= alpha - beta u_z);
        m(0) = (mb_x, mb_y, sum tau_i) since R(0) = I (eq. 10)."""
        n = self.n
        tau = z[:n]
        theta = ca.vertcat(*[alpha[i] + tau[i] * transmission[i] for i in range(n)])
        m0 = ca.vertcat(z[n], z[n + 1], ca.sum1(tau))
        return ca.vertcat(theta, tau, _pack_rod(ca.DM.zeros(3), ca.DM.eye(3), z[n + 2:n + 5], m0))

    def rhs(self, x, sp, alpha, loads):
        n = self.n
        theta, tau = x[:n], x[n:2 * n]
        p, R, nf, m = _split_rod(x, 2 * n)
        mb = R.T @ m
        u0x, u0y = bishop_curvature(sp, theta, mb)
        dtau = torsion_rates(sp, theta, u0x, u0y, (R.T @ loads["l"])[2])
        dtheta = [0 if s is None else tau[i] / s[1] for i, s in enumerate(sp)]  # eq. 4
        rod = rod_derivatives(R, nf, m, ca.vertcat(u0x, u0y, 0), loads["f"], loads["l"])
        return ca.vertcat(*dtheta, *dtau, _pack_rod(*rod))

    def tube_end(self, x, i):
        """Free distal end of a non-tip tube: u_iz(d_i) = 0."""
        return x[self.n + i]

    def tip(self, x, alpha, loads):
        return _tip_conditions(self, x, alpha, loads)

    def rod(self, x):
        return _split_rod(x, 2 * self.n)

    def twist(self, x, alpha):
        return x[:self.n], x[self.n:2 * self.n]

    def curvature(self, x, sp, alpha):
        _, R, _, m = _split_rod(x, 2 * self.n)
        return ca.vertcat(*bishop_curvature(sp, x[:self.n], R.T @ m), 0)


@dataclass(frozen=True)
class Rigid:
    """The torsionally rigid model: theta_i(s) = alpha_i, no torsion states.
    x = [p, R, n, m]; z = [n(0), m(0)]."""

    n: int
    name = "rigid"
    nx = 18
    nz = 6

    def state_names(self):
        return list(_ROD_NAMES)

    def initial(self, z, alpha, transmission):
        return _pack_rod(ca.DM.zeros(3), ca.DM.eye(3), z[:3], z[3:6])

    def rhs(self, x, sp, alpha, loads):
        return _pack_rod(*rod_derivatives(*self._rod_and_u(x, sp, alpha), loads["f"], loads["l"]))

    def _rod_and_u(self, x, sp, alpha):
        _, R, nf, m = _split_rod(x, 0)
        u0x, u0y = bishop_curvature(sp, alpha, R.T @ m)
        return R, nf, m, ca.vertcat(u0x, u0y, 0)

    def tube_end(self, x, i):
        return None

    def tip(self, x, alpha, loads):
        return _tip_conditions(self, x, alpha, loads)

    def rod(self, x):
        return _split_rod(x, 0)

    def twist(self, x, alpha):
        return alpha, ca.DM.zeros(self.n)

    def curvature(self, x, sp, alpha):
        return self._rod_and_u(x, sp, alpha)[3]


@dataclass(frozen=True)
class Single:
    """The single-tube approximation (paper Sec. III, eqs 23-26). The unloaded multi-tube
    model (theta, tau and its body-frame moment mbu; with no load mb' = -u0 x mb) is
    integrated alongside one Cosserat rod whose precurvature is that model's u0 and whose
    stiffness is K0 = diag(sum kxy, sum kxy, sum kz): u = uhat0 + K0^-1 R^T m, R' = R hat(u).
    x = [theta (n), tau (n), mbu (3), p, R, n, m]; z = [tau(0), mbu_x(0), mbu_y(0), n(0), m(0)]."""

    n: int
    name = "single"

    @property
    def nx(self):
        return 2 * self.n + 21

    @property
    def nz(self):
        return self.n + 8

    def state_names(self):
        return ([f"theta_{i + 1}" for i in range(self.n)] + [f"tau_{i + 1}" for i in range(self.n)]
                + ["mbu_x", "mbu_y", "mbu_z"] + _ROD_NAMES)

    def initial(self, z, alpha, transmission):
        n = self.n
        tau = z[:n]
        theta = ca.vertcat(*[alpha[i] + tau[i] * transmission[i] for i in range(n)])
        mbu = ca.vertcat(z[n], z[n + 1], ca.sum1(tau))
        return ca.vertcat(theta, tau, mbu,
                          _pack_rod(ca.DM.zeros(3), ca.DM.eye(3), z[n + 2:n + 5], z[n + 5:n + 8]))

    def rhs(self, x, sp, alpha, loads):
        n = self.n
        theta, tau, mbu = x[:n], x[n:2 * n], x[2 * n:2 * n + 3]
        _, R, nf, m = _split_rod(x, 2 * n + 3)
        u0x, u0y = bishop_curvature(sp, theta, mbu)  # unloaded multi-tube curvature (eq. 9)
        dtau = torsion_rates(sp, theta, u0x, u0y, 0)
        dtheta = [0 if s is None else tau[i] / s[1] for i, s in enumerate(sp)]
        dmbu = -ca.cross(ca.vertcat(u0x, u0y, 0), mbu)
        u = self._rod_curvature(sp, u0x, u0y, R, m)
        rod = rod_derivatives(R, nf, m, u, loads["f"], loads["l"])
        return ca.vertcat(*dtheta, *dtau, dmbu, _pack_rod(*rod))

    @staticmethod
    def _rod_curvature(sp, u0x, u0y, R, m):
        kxy = sum(s[0] for s in sp if s is not None)
        kz = sum(s[1] for s in sp if s is not None)
        mb = R.T @ m
        return ca.vertcat(u0x + mb[0] / kxy, u0y + mb[1] / kxy, mb[2] / kz)  # eq. 24

    def tube_end(self, x, i):
        return x[self.n + i]

    def tip(self, x, alpha, loads):
        return ca.vertcat(x[2 * self.n:2 * self.n + 3], _tip_conditions(self, x, alpha, loads))

    def rod(self, x):
        return _split_rod(x, 2 * self.n + 3)

    def twist(self, x, alpha):
        return x[:self.n], x[self.n:2 * self.n]

    def curvature(self, x, sp, alpha):
        n = self.n
        _, R, _, m = _split_rod(x, 2 * n + 3)
        u0x, u0y = bishop_curvature(sp, x[:n], x[2 * n:2 * n + 3])
        return self._rod_curvature(sp, u0x, u0y, R, m)


_ROD_NAMES = (["p_x", "p_y", "p_z"] + [f"R_{r}{c}" for c in range(3) for r in range(3)]
              + ["n_x", "n_y", "n_z", "m_x", "m_y", "m_z"])

MODELS = {"multi": Multi, "single": Single, "rigid": Rigid}


def check_model(name) -> str:
    """``name`` if it names a model; else an `InputError` with the allowed names."""
    if not isinstance(name, str) or name not in MODELS:
        raise InputError("model", f"unknown model {name!r}; allowed: {', '.join(MODELS)}")
    return name


def make_model(name: str, n: int):
    return MODELS[check_model(name)](n)
