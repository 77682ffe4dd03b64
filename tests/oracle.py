"""Independent test oracle for hfvctl, written only from /work/shared/SPEC.md
(and the seed paper).  It deliberately does NOT import hfvctl.

Plain scalar math + numpy.  Equation references: "SPEC 2" = section 2 of
SPEC.md, "(n)" = equation n of the paper.
"""
import math

import numpy as np

# Trim at V = 7700 ft/s, h = 85000 ft, gamma = 0 (values supplied with the brief).
TRIM_ALPHA = 0.028726447763688
TRIM_PHI = 0.2680611455511322
TRIM_DE = 0.21891918306850508

STAGES = ('V', 'h', 'gamma', 'theta', 'Q')


# ---------------------------------------------------------------- parameters
def default_params():
    """SPEC 2 default parameter table (CFM values + calibrated N coefficients)."""
    return {
        'm': 300.0, 'Iyy': 5.0e5, 'g': 32.174, 'S': 17.0, 'cbar': 17.0,
        'z_T': 8.36, 'rho0': 6.7429e-5, 'h0': 85000.0, 'hs': 21358.8,
        'CL_a': 4.6773, 'CL_de': 0.76224, 'CL_0': -0.018714,
        'CD_a2': 5.8224, 'CD_a': -0.045315, 'CD_de2': 0.81993,
        'CD_de': 2.7699e-4, 'CD_0': 0.010131,
        'CM_a2': 6.2926, 'CM_a': 2.1335, 'CM_0': 0.18979, 'c_e': -1.2897,
        'beta': (-3.7693e5, -3.7225e4, 2.6814e4, -1.7277e4,
                 3.5542e4, -2.4216e3, 6.3785e3, -100.90),
        'zeta1': 0.02, 'zeta2': 0.02, 'omega1': 21.6, 'omega2': 50.5,
        'psi1': 0.0, 'psi2': 0.0,
        # calibrated: N_i^alpha = omega_i^2 eta_i* / alpha*  (SPEC 2)
        'N1_a2': 0.0, 'N1_a': 15754.234694205907, 'N1_0': 0.0,
        'N2_a2': 0.0, 'N2_a': 70728.6954417052, 'N2_de': 0.0, 'N2_0': 0.0,
    }


# --------------------------------------------------------------------- plant
def forces(V, h, alpha, Phi, delta_e, P):
    """Aerodynamic/propulsive forces and generalised forces, SPEC 2."""
    rho = P['rho0'] * math.exp(-(h - P['h0']) / P['hs'])   # rho = rho0 exp(-(h-h0)/hs)
    qbar = 0.5 * rho * V * V                                 # qbar = rho V^2 / 2
    b1, b2, b3, b4, b5, b6, b7, b8 = P['beta']
    a = alpha
    T = ((b1 * Phi + b2) * a ** 3 + (b3 * Phi + b4) * a ** 2
         + (b5 * Phi + b6) * a + (b7 * Phi + b8))
    D = qbar * P['S'] * (P['CD_a2'] * a ** 2 + P['CD_a'] * a
                         + P['CD_de2'] * delta_e ** 2 + P['CD_de'] * delta_e
                         + P['CD_0'])
    L = qbar * P['S'] * (P['CL_a'] * a + P['CL_de'] * delta_e + P['CL_0'])
    M = P['z_T'] * T + qbar * P['S'] * P['cbar'] * (
        P['CM_a2'] * a ** 2 + P['CM_a'] * a + P['CM_0'] + P['c_e'] * delta_e)
    N1 = P['N1_a2'] * a ** 2 + P['N1_a'] * a + P['N1_0']
    N2 = P['N2_a2'] * a ** 2 + P['N2_a'] * a + P['N2_de'] * delta_e + P['N2_0']
    return {'qbar': qbar, 'T': T, 'D': D, 'L': L, 'M': M, 'N1': N1, 'N2': N2}


def plant_rhs(x, u, P, d=(0.0, 0.0, 0.0)):
    """Full model Eq. (1)-(2) / SPEC 2.  d = (d_V, d_gamma, d_Q) additive."""
    V, h, gam, th, Q = x['V'], x['h'], x['gamma'], x['theta'], x['Q']
    e1, e1d, e2, e2d = x['eta1'], x['eta1_dot'], x['eta2'], x['eta2_dot']
    alpha = th - gam                                         # alpha = theta - gamma
    F = forces(V, h, alpha, u['Phi'], u['delta_e'], P)
    T, D, L, M = F['T'], F['D'], F['L'], F['M']
    m, g, Iyy = P['m'], P['g'], P['Iyy']
    psi1, psi2 = P['psi1'], P['psi2']

    Vdot = (T * math.cos(alpha) - D) / m - g * math.sin(gam)
    hdot = V * math.sin(gam)
    gamdot = (T * math.sin(alpha) + L) / (m * V) - g * math.cos(gam) / V
    thdot = Q

    # Flexible modes, SPEC 2, written as A @ [eta1_dd, eta2_dd] = b:
    #   k1 eta1_dd + (psi1 psi2/Iyy) eta2_dd = -2 z1 w1 eta1_d - w1^2 eta1 + N1 - psi1 M/Iyy
    #   (psi2 psi1/Iyy) eta1_dd + k2 eta2_dd = -2 z2 w2 eta2_d - w2^2 eta2 + N2 - psi2 M/Iyy
    #   k_i = 1 + psi_i^2/Iyy
    k1 = 1.0 + psi1 ** 2 / Iyy
    k2 = 1.0 + psi2 ** 2 / Iyy
    A = np.array([[k1, psi1 * psi2 / Iyy],
                  [psi2 * psi1 / Iyy, k2]])
    b = np.array([
        -2.0 * P['zeta1'] * P['omega1'] * e1d - P['omega1'] ** 2 * e1
        + F['N1'] - psi1 * M / Iyy,
        -2.0 * P['zeta2'] * P['omega2'] * e2d - P['omega2'] ** 2 * e2
        + F['N2'] - psi2 * M / Iyy,
    ])
    e1dd, e2dd = np.linalg.solve(A, b)
    Qdot = (M + psi1 * e1dd + psi2 * e2dd) / Iyy           # Qdot, SPEC 2

    return {'V': Vdot + d[0], 'h': hdot, 'gamma': gamdot + d[1],
            'theta': thdot, 'Q': Qdot + d[2],
            'eta1': e1d, 'eta1_dot': float(e1dd),
            'eta2': e2d, 'eta2_dot': float(e2dd)}


# ----------------------------------------------------------------- actuators
def deadzone(u, u_a, u_b, k_r, k_l):
    """Dead-zone Eq. (3), SPEC 3."""
    if u > u_a:
        return k_r * (u - u_a)
    elif u < u_b:
        return k_l * (u - u_b)
    else:                                                    # u_b <= u <= u_a
        return 0.0


def bouc_wen_rhs(u_cmd, u_servo, ell, tau, c, omega, n):
    """Servo u_a' = (u - u_a)/tau and Bouc-Wen (4), standard form (SPEC 3):
    ell' = udot - c|udot| |ell|^(n-1) ell - omega udot |ell|^n, with udot = u_a'."""
    udot = (u_cmd - u_servo) / tau
    ell_dot = (udot - c * abs(udot) * abs(ell) ** (n - 1) * ell
               - omega * udot * abs(ell) ** n)
    return udot, ell_dot


def bouc_wen_out(u_servo, ell, a, b):
    """v = a b u + (1 - a) b ell, Eq. (4)."""
    return a * b * u_servo + (1.0 - a) * b * ell


# ---------------------------------------------------------- reference filter
def ref_filter_rhs(x1, x2, u, wn=0.03, zeta=0.95):
    """wn^2/(s^2 + 2 zeta wn s + wn^2), Eq. (59)-(60): x1 = y_ref, x2 = y_ref_dot."""
    x1dot = x2
    x2dot = wn * wn * (u - x1) - 2.0 * zeta * wn * x2
    return x1dot, x2dot


# ---------------------------------------------------------------- controller
def _iota(t, G):
    """AATC: iota(t) = 1/(t^2 + 0.1) (SPEC 5.1); CATC: iota0 (SPEC 5.2)."""
    if G['iota_mode'] == 'aatc':
        return 1.0 / (t * t + 0.1)
    elif G['iota_mode'] == 'catc':
        return G['iota0']
    raise ValueError(G['iota_mode'])


def _stage(s, e, n, t, xc, G, dxc):
    """One back-stepping stage, (16)/(27)/(32)/(33)/(44) generalised:
    out = -n k e - n varsigma R(Nhat, ehat, iota) - n c ehat |I|,
    R = Nhat^2 ehat / sqrt(Nhat^2 ehat^2 + iota^2), ehat = e/E,
    dI/dt = ehat, dNhat/dt = r |ehat| (35)."""
    E = G.get('E_' + s, 1.0)
    ehat = e / E
    iota = max(_iota(t, G), G.get('iota_floor_' + s, 0.0))
    Nhat = xc['Nhat_' + s]
    I = xc['I_' + s]
    R = Nhat ** 2 * ehat / math.sqrt(Nhat ** 2 * ehat ** 2 + iota ** 2)
    out = (-n * G['k_' + s] * e
           - n * G['varsigma_' + s] * R
           - n * G['c_' + s] * ehat * abs(I))   # -n2 c e I, n2 = sign(g I)
    dxc['I_' + s] = ehat
    dxc['Nhat_' + s] = G['r_' + s] * abs(ehat)
    return out


def controller(t, y, ref, xc, G):
    """AATC / CATC law of SPEC 5.1-5.3.  Returns (outputs, state_derivatives)."""
    dxc = {}
    V = y['V']
    # velocity, (16) + feed-forward (5.3 item 2)
    e_V = V - ref['V_ref']
    Phi_cmd = G['Phi_ff'] + _stage('V', e_V, G['n_V'], t, xc, G, dxc)
    # altitude, (27) ('paper') or rate form (5.3 item 1)
    e_h = y['h'] - ref['h_ref']
    out_h = _stage('h', e_h, 1.0, t, xc, G, dxc)
    if G['altitude_form'] == 'paper':
        chi_gamma = out_h
    elif G['altitude_form'] == 'rate':
        chi_gamma = (ref['h_ref_dot'] + out_h) / V           # out_h = hdot_cmd [ft/s]
    else:
        raise ValueError(G['altitude_form'])
    # flight-path angle, (32)
    e_gamma = y['gamma'] - chi_gamma
    chi_theta = G['alpha_ff'] + _stage('gamma', e_gamma, G['n_gamma'], t, xc, G, dxc)
    # pitch angle, (33) with varsigma_theta (misprint 5)
    e_theta = y['theta'] - chi_theta
    chi_Q = _stage('theta', e_theta, 1.0, t, xc, G, dxc)
    # pitch rate, (44)
    e_Q = y['Q'] - chi_Q
    delta_e_cmd = G['delta_e_ff'] + _stage('Q', e_Q, G['n_Q'], t, xc, G, dxc)
    outputs = {'Phi_cmd': Phi_cmd, 'delta_e_cmd': delta_e_cmd,
               'e_V': e_V, 'e_h': e_h, 'e_gamma': e_gamma,
               'e_theta': e_theta, 'e_Q': e_Q, 'chi_gamma': chi_gamma,
               'chi_theta': chi_theta, 'chi_Q': chi_Q}
    return outputs, dxc


# ------------------------------------------------------------------- presets
def paper_gains():
    """SPEC 5.1 'paper' preset: design parameters as printed."""
    G = {'n_V': 1.0, 'n_gamma': 1.0, 'n_Q': -1.0,
         'altitude_form': 'paper', 'Phi_ff': 0.0, 'delta_e_ff': 0.0,
         'alpha_ff': 0.0, 'iota_mode': 'aatc', 'iota0': 0.1}
    for s in STAGES:
        G['k_' + s] = 2.0
        G['varsigma_' + s] = 2.0
        G['r_' + s] = 0.01
        G['c_' + s] = 1e-4
        G['E_' + s] = 1.0
        G['iota_floor_' + s] = 0.0
    G['k_V'] = 1.0
    G['varsigma_V'] = 1.0
    return G


def tuned_gains(Phi_ff=TRIM_PHI, delta_e_ff=TRIM_DE, alpha_ff=TRIM_ALPHA):
    """SPEC 5.3 'tuned' preset (rate form, trim feed-forward, new gains,
    r_h = 1e-3, E_Q = 0.01); everything else from the paper."""
    G = paper_gains()
    G['altitude_form'] = 'rate'
    G['Phi_ff'] = Phi_ff
    G['delta_e_ff'] = delta_e_ff
    G['alpha_ff'] = alpha_ff
    G['k_V'], G['k_h'], G['k_gamma'], G['k_theta'], G['k_Q'] = 1.0, 0.2, 5.0, 2.0, 15.0
    G['r_h'] = 1e-3
    G['E_Q'] = 0.01
    return G


def catc_gains(base):
    """SPEC 5.2: same structure/gains, constant iota0 = 0.1, all c = 0."""
    G = dict(base)
    G['iota_mode'] = 'catc'
    G['iota0'] = 0.1
    for s in STAGES:
        G['c_' + s] = 0.0
    return G


def params(**changes):
    """default_params() with some entries changed."""
    P = default_params()
    P.update(changes)
    return P


#: Coupled parameter changes used by the tests: psi^2/Iyy = 0.32 and 0.18, so
#: the 2x2 flexible solve is far from diagonal, and every N coefficient non-zero.
COUPLED = dict(psi1=400.0, psi2=-300.0, N1_a2=2.0e4, N1_a=1.6e4, N1_0=35.0,
               N2_a2=-3.0e4, N2_a=7.0e4, N2_de=1.2e4, N2_0=-20.0)


if __name__ == "__main__":
    P = default_params()
    x = {'V': 7700.0, 'h': 85000.0, 'gamma': 0.0, 'theta': TRIM_ALPHA,
         'Q': 0.0, 'eta1': 0.97, 'eta1_dot': 0.0, 'eta2': 0.7967,
         'eta2_dot': 0.0}
    u = {'Phi': TRIM_PHI, 'delta_e': TRIM_DE}
    dx = plant_rhs(x, u, P)
    for k, v in dx.items():
        print(f'd{k:<9s}/dt = {v: .3e}')
    print(f'max |derivative| = {max(abs(v) for v in dx.values()):.3e}')
