"""The compiled right-hand side and fixed-step RK4 integrator (numba, no Python in the loop).

State vector ``y`` for N inertias, Na absorbers, Nd DMF couplings::

    y[0:N]            angles q_i [rad]
    y[N:2N]           speeds w_i [rad/s]
    y[2N:2N+Na]       pendulum swing phi_k [rad] (relative to the carrier)
    y[2N+Na:2N+2Na]   swing rate phi_k' [rad/s]
    y[2N+2Na:+Nd]     Bouc-Wen hysteresis state z_d [rad]
    y[-2], y[-1]      governor: filtered speed [rad/s] and integral of the speed error [rad]

Absorber k (carrier c, s = 0 bifilar, 1 simple), with
M11 = J_c + I + m (R^2 + l^2 + 2 R l cos phi),
M12 = m (l^2 + R l cos phi) + s I, M22 = m l^2 + s I::

    M11 a'' + M12 phi'' = T_c + m R l sin phi (2 a' phi' + phi'^2)
    M12 a'' + M22 phi'' = -m R l a'^2 sin phi - (Ca + Ca_speed |a'|) phi'
                          - mu_p m (R + l) a'^2 tanh(phi' / v_p)   (pin friction)

solved in closed form by eliminating phi'' (any number of absorbers per carrier).  DMF coupling
between primary i and secondary j, x = q_i - q_j::

    T_dmf = K(Omega_i) x [two-stage, stops] + k_h(Omega_i) z + c x'
    z'    = A x' - b |x'| |z|^(n-1) z - g x' |z|^n
    k_h(Omega) = k_h + k_h2 Omega^2 + k_t |spring|   (arc-spring friction on the guide:
                 centrifugal and spring-force normal load, docs/model.md section 3)

The ``P`` tuple is built by :func:`dmf_cpva_ros.model.chain.Model.params`.
"""
import math

import numba as nb
import numpy as np

N_AUX_FIXED = 2  # aux[0] = IMEP [Pa], aux[1] = reference speed [rad/s], then one T_dmf per DMF


# Every index the kernels take from an array (the chain's inertia numbers, block offsets,
# the engine table's point) or compute from a shape goes through _nn.  numba turns a signed
# index into ``i < 0 ? i + size : i`` (Python's negative indexing) unless it can prove
# i >= 0, which it can for range() counters only; the mask clears the sign bit, so LLVM
# drops that select and the address arithmetic around it.  The indices here are never
# negative (the chain builds them from positions), so the results are bit for bit the same;
# measured 2026-12-24 on the 18 s bifilar run-up: etd4 1.38-1.45 x, RK4 and Verlet 1.22 x,
# exp 1.10 x faster (docs/model.md section 10).
@nb.njit(inline='always')
def _nn(i):
    """``i`` (an int64 known to be >= 0) with its sign bit cleared: no wrap-around check."""
    return i & 0x7FFFFFFFFFFFFFFF


@nb.njit(cache=True, error_model='numpy', inline='always')
def profile_ref(t, prof_t, prof_w, prof_par):
    """Reference speed and its rate at time t: piecewise linear + slow sinusoidal wander."""
    n = _nn(prof_t.shape[0])
    if t <= prof_t[0]:
        w, dw = prof_w[0], 0.0
    elif t >= prof_t[n - 1]:
        w, dw = prof_w[n - 1], 0.0
    else:
        k = 0
        while prof_t[k + 1] < t:
            k += 1
        span = prof_t[k + 1] - prof_t[k]
        dw = (prof_w[k + 1] - prof_w[k]) / span
        w = prof_w[k] + dw * (t - prof_t[k])
    amp, freq = prof_par[0], prof_par[1]
    if amp != 0.0:
        arg = 2.0 * math.pi * freq * t
        w += amp * math.sin(arg)
        dw += amp * 2.0 * math.pi * freq * math.cos(arg)
    return w, dw


@nb.njit(cache=True, error_model='numpy', inline='always')
def bouc_wen_rate(xd, z, A, b, g, n):
    """Improved Bouc-Wen: z' = A x' - b |x'| |z|^(n-1) z - g x' |z|^n."""
    az = abs(z)
    if n == 1.0:
        return A * xd - b * abs(xd) * z - g * xd * az
    azn1 = az ** (n - 1.0)
    return A * xd - b * abs(xd) * azn1 * z - g * xd * azn1 * az


@nb.njit(cache=True, error_model='numpy', inline='always')
def cyl_torque(theta, wc, imep, e_tab, e_par):
    """Torque of one cylinder [N*m] at its crank angle ``theta`` [rad] (firing phase
    removed) and speed ``wc``: tables over one cycle (T_mot, T_unit per Pa IMEP, G = s' s'';
    ``e_tab[point, table]``), linear interpolation on a fine grid of the band-limited
    series."""
    nt = e_tab.shape[0] - 1
    u = theta * e_par[3]
    u -= nt * math.floor(u / nt)
    i0 = _nn(int(u))
    if i0 >= nt:
        i0 = nt - 1
    fr = u - i0
    t0 = e_tab[i0, 0] + fr * (e_tab[i0 + 1, 0] - e_tab[i0, 0])
    tu = e_tab[i0, 1] + fr * (e_tab[i0 + 1, 1] - e_tab[i0, 1])
    tg = e_tab[i0, 2] + fr * (e_tab[i0 + 1, 2] - e_tab[i0, 2])
    tq = t0 + imep * tu - e_par[1] * wc * wc * tg
    if e_par[2] != 0.0:
        tq -= e_par[2] * math.tanh(wc)
    return tq


@nb.njit(cache=True, error_model='numpy')
def rhs(t, y, dy, aux, wk, P):
    """dy = f(t, y); aux = (IMEP, reference speed, T_dmf...); wk a work array of
    2N + 3 Na + 1.  ``P`` from :meth:`Model.params`."""
    (J, cabs, s_i, s_j, s_k, s_c, d_i, d_j, d_p, a_c, a_p, e_cyl, e_phase, e_tab, e_par,
     g_par, l_i, l_p, x_i, x_p, prof_t, prof_w, prof_par) = P
    rhs_a(t, y, dy, aux, wk, J, cabs, s_i, s_j, s_k, s_c, d_i, d_j, d_p, a_c, a_p, e_cyl,
          e_phase, e_tab, e_par, g_par, l_i, l_p, x_i, x_p, prof_t, prof_w, prof_par)


# The integrators unpack P once and call rhs_a with the arrays: unpacking a 23-array tuple
# on every call cost more than the right-hand side itself (reference counting).
@nb.njit(cache=True, error_model='numpy', inline='always')
def rhs_a(t, y, dy, aux, wk, J, cabs, s_i, s_j, s_k, s_c, d_i, d_j, d_p, a_c, a_p, e_cyl,
          e_phase, e_tab, e_par, g_par, l_i, l_p, x_i, x_p, prof_t, prof_w, prof_par):
    n = _nn(J.shape[0])
    na = _nn(a_c.shape[0])
    # wk[0:n] torques, wk[n:2n] effective masses, then per absorber M12, M22, G2
    for k in range(n):
        wk[k] = -cabs[k] * y[n + k]
        wk[n + k] = J[k]
        dy[k] = y[n + k]
    _drive(t, y, dy, aux, wk, n, na, d_i.shape[0], e_cyl, e_phase, e_tab, e_par, g_par, l_i,
           l_p, prof_t, prof_w, prof_par)
    # linear shafts
    for k in range(s_i.shape[0]):
        a = _nn(s_i[k])
        b = _nn(s_j[k])
        tq = s_k[k] * (y[a] - y[b]) + s_c[k] * (y[n + a] - y[n + b])
        wk[a] -= tq
        wk[b] += tq
    _couplings(t, y, dy, aux, wk, n, na, d_i, d_j, d_p, l_i, l_p, x_i, x_p)
    _absorbers(y, dy, wk, n, a_c, a_p)
    for k in range(n):
        dy[n + k] = wk[k] / wk[n + k]
    o12 = 2 * n
    i_phid = 2 * n + na
    for k in range(na):
        dy[i_phid + k] = ((wk[o12 + 3 * k + 2] - wk[o12 + 3 * k] * dy[n + _nn(a_c[k])])
                          / wk[o12 + 3 * k + 1])


# rhs_a in parts (the order of its sums kept, so that its results stay bit for bit): the
# governor and the engine, the DMF couplings with the loads and external torques, the
# absorbers.  Only the inertias where the exp schemes' remainder lives (Model.active_inertias)
# receive anything from them.
@nb.njit(cache=True, error_model='numpy', inline='always')
def _drive(t, y, dy, aux, wk, n, na, nd, e_cyl, e_phase, e_tab, e_par, g_par, l_i, l_p,
           prof_t, prof_w, prof_par):
    """Governor (its rates into dy, IMEP and the reference speed into aux) and the cylinder
    torques added into wk."""
    i_g = 2 * n + 2 * na + nd
    w_ref, dw_ref = profile_ref(t, prof_t, prof_w, prof_par)
    imep = 0.0
    if g_par[0] > 0.0:
        gi = _nn(int(g_par[1]))
        kp, ki, tau, j_tot, tpi = g_par[2], g_par[3], g_par[4], g_par[5], g_par[6]
        w_f = y[i_g]
        t_ff = j_tot * dw_ref + g_par[7] * w_ref
        if g_par[8] != 0.0:
            t_ff += g_par[8] * math.tanh(w_ref)
        for k in range(l_i.shape[0]):
            t_ff += l_p[k, 0] + l_p[k, 1] * w_ref + l_p[k, 2] * w_ref * abs(w_ref)
        err = w_ref - w_f
        imep = (t_ff + kp * err + ki * y[i_g + 1]) / tpi
        dy[i_g] = (y[n + gi] - w_f) / tau
        dy[i_g + 1] = err
        if imep > e_par[5]:
            imep = e_par[5]
            if err > 0.0:
                dy[i_g + 1] = 0.0
        elif imep < e_par[4]:
            imep = e_par[4]
            if err < 0.0:
                dy[i_g + 1] = 0.0
    else:
        dy[i_g] = 0.0
        dy[i_g + 1] = 0.0
    aux[0] = imep
    aux[1] = w_ref

    # engine cylinders: tables over one cycle (T_mot, T_unit per Pa IMEP, G = s' s''),
    # linear interpolation on a fine grid of the band-limited series
    if e_par[0] > 0.0:
        for c in range(e_cyl.shape[0]):
            k_in = _nn(e_cyl[c])
            wk[k_in] += cyl_torque(y[k_in] - e_phase[c], y[n + k_in], imep, e_tab, e_par)


@nb.njit(cache=True, error_model='numpy', inline='always')
def _couplings(t, y, dy, aux, wk, n, na, d_i, d_j, d_p, l_i, l_p, x_i, x_p):
    """DMF torques (Bouc-Wen rates into dy, the torques into aux), loads and external
    torques, added into wk."""
    nd = _nn(d_i.shape[0])
    i_z = 2 * n + 2 * na
    # DMF couplings: K1,K2,knee,Kc,stop,Kstop,c,kh,A,b,g,n,kh2,kt
    for k in range(nd):
        a = _nn(d_i[k])
        b = _nn(d_j[k])
        x = y[a] - y[b]
        xd = y[n + a] - y[n + b]
        wa = y[n + a]
        k1 = d_p[k, 0] + d_p[k, 3] * wa * wa
        ax = abs(x)
        sg_x = 1.0 if x >= 0.0 else -1.0
        knee = d_p[k, 2]
        if d_p[k, 1] > 0.0 and ax > knee:
            spring = sg_x * (k1 * knee + d_p[k, 1] * (ax - knee))
        else:
            spring = k1 * x
        if d_p[k, 5] > 0.0 and ax > d_p[k, 4]:
            spring += sg_x * d_p[k, 5] * (ax - d_p[k, 4])
        z = y[i_z + k]
        dy[i_z + k] = bouc_wen_rate(xd, z, d_p[k, 8], d_p[k, 9], d_p[k, 10], d_p[k, 11])
        kh = d_p[k, 7] + d_p[k, 12] * wa * wa
        if d_p[k, 13] != 0.0:
            # arc springs pressed on the guide by their own spring force (capstan):
            # friction (1 - exp(-mu_arc wrap_angle)) |spring|, carried by z / z_u
            kh += d_p[k, 13] * abs(spring)
        tq = spring + kh * z + d_p[k, 6] * xd
        aux[N_AUX_FIXED + k] = tq
        wk[a] -= tq
        wk[b] += tq

    # loads and external torques
    for k in range(l_i.shape[0]):
        li = _nn(l_i[k])
        wl = y[n + li]
        wk[li] -= l_p[k, 0] + l_p[k, 1] * wl + l_p[k, 2] * wl * abs(wl)
    for k in range(x_i.shape[0]):
        tx = x_p[k, 0]
        if x_p[k, 1] != 0.0:
            if x_p[k, 2] > 0.0:
                tx += x_p[k, 1] * math.sin(x_p[k, 2] * y[_nn(x_i[k])] + x_p[k, 4])
            else:
                tx += x_p[k, 1] * math.sin(2.0 * math.pi * x_p[k, 3] * t + x_p[k, 4])
        wk[_nn(x_i[k])] += tx


@nb.njit(cache=True, error_model='numpy', inline='always')
def _absorbers(y, dy, wk, n, a_c, a_p):
    """Absorbers: the phi-dependent effective mass and torque of each carrier added into wk
    (phi'' eliminated into the carrier equation), M12, M22, G2 kept from wk[2n] on for the
    swing's acceleration, the swing angle's rate into dy."""
    na = _nn(a_c.shape[0])
    i_phi = 2 * n
    i_phid = 2 * n + na
    o12 = 2 * n
    for k in range(na):
        c = _nn(a_c[k])
        m, R, l, I, ca, s = a_p[k, 0], a_p[k, 1], a_p[k, 2], a_p[k, 3], a_p[k, 4], a_p[k, 5]
        phi = y[i_phi + k]
        phid = y[i_phid + k]
        cp = math.cos(phi)
        sp = math.sin(phi)
        wc = y[n + c]
        if a_p[k, 6] != 0.0:
            ca += a_p[k, 6] * abs(wc)       # damping ratio independent of the speed
        mrl = m * R * l
        M11 = I + m * (R * R + l * l + 2.0 * R * l * cp)
        M12 = m * (l * l + R * l * cp) + s * I
        M22 = m * l * l + s * I
        G1 = mrl * sp * (2.0 * wc * phid + phid * phid)
        G2 = -mrl * wc * wc * sp - ca * phid
        if a_p[k, 7] != 0.0:
            # sliding friction at the pin, pressed by the centrifugal force m (R + l) Omega^2
            G2 -= a_p[k, 7] * wc * wc * math.tanh(phid * a_p[k, 8])
        wk[n + c] += M11 - M12 * M12 / M22
        wk[c] += G1 - M12 * G2 / M22
        wk[o12 + 3 * k] = M12
        wk[o12 + 3 * k + 1] = M22
        wk[o12 + 3 * k + 2] = G2
        dy[i_phi + k] = phid


@nb.njit(cache=True, error_model='numpy', inline='always')
def store_row(row, t, y, deriv, aux, n, w_max, out_t, out_y, out_a, out_aux):
    """Store state, acceleration and aux at ``row``; 0 ok, 1 non-finite, 2 runaway speed."""
    row = _nn(row)
    out_t[row] = t
    for q in range(y.shape[0]):
        out_y[row, q] = y[q]
    for q in range(n):
        out_a[row, q] = deriv[n + q]
    for q in range(aux.shape[0]):
        out_aux[row, q] = aux[q]
    for q in range(y.shape[0]):
        if not math.isfinite(y[q]):
            return 1
    for q in range(n):
        if abs(y[n + q]) > w_max:
            return 2
    return 0


# The integrators allocate nothing: their work vectors are rows of ``work`` (the caller's
# 2-D array, at least 15 rows by max(state, 3 N, 2 N + 3 Na + 1, aux) columns), so that they
# compile without numba's reference-counted runtime (_nrt=False).  With it, every inlined
# call re-bound its ~25 array arguments and paid an atomic incref / decref for each, per
# step: 15 % of the Verlet kernel's time in NRT_incref / NRT_decref (perf), about 1.6 x
# its run time in all.
@nb.njit(cache=True, error_model='numpy', _nrt=False)
def integrate(y, t0, dt, n_steps, stride, w_max, out_t, out_y, out_a, out_aux, P, work):
    """Advance ``y`` in place by ``n_steps`` RK4 steps of ``dt``; store every ``stride``-th
    state (before the step) with its acceleration and aux values.

    Returns (status, t_reached): status 0 ok, 1 non-finite state, 2 speed above ``w_max``.
    """
    (J, cabs, s_i, s_j, s_k, s_c, d_i, d_j, d_p, a_c, a_p, e_cyl, e_phase, e_tab, e_par,
     g_par, l_i, l_p, x_i, x_p, prof_t, prof_w, prof_par) = P
    ns = _nn(y.shape[0])
    n = _nn(J.shape[0])
    na_ = _nn(a_c.shape[0])
    k1 = work[0, :ns]
    k2 = work[1, :ns]
    k3 = work[2, :ns]
    k4 = work[3, :ns]
    yt = work[4, :ns]
    aux = work[5, :out_aux.shape[1]]
    aux_d = work[6, :out_aux.shape[1]]
    wk = work[7, :2 * n + 3 * na_ + 1]
    t = t0
    row = 0
    n_rows = out_t.shape[0]
    for step in range(n_steps):
        rhs_a(t, y, k1, aux, wk,
              J, cabs, s_i, s_j, s_k, s_c, d_i, d_j, d_p, a_c, a_p,
              e_cyl, e_phase, e_tab, e_par, g_par, l_i, l_p, x_i, x_p, prof_t, prof_w, prof_par)
        if step % stride == 0 and row < n_rows:
            status = store_row(row, t, y, k1, aux, n, w_max, out_t, out_y, out_a, out_aux)
            if status:
                return status, t
            row += 1
        h2 = 0.5 * dt
        for q in range(ns):
            yt[q] = y[q] + h2 * k1[q]
        rhs_a(t + h2, yt, k2, aux_d, wk,
              J, cabs, s_i, s_j, s_k, s_c, d_i, d_j, d_p, a_c, a_p,
              e_cyl, e_phase, e_tab, e_par, g_par, l_i, l_p, x_i, x_p, prof_t, prof_w, prof_par)
        for q in range(ns):
            yt[q] = y[q] + h2 * k2[q]
        rhs_a(t + h2, yt, k3, aux_d, wk,
              J, cabs, s_i, s_j, s_k, s_c, d_i, d_j, d_p, a_c, a_p,
              e_cyl, e_phase, e_tab, e_par, g_par, l_i, l_p, x_i, x_p, prof_t, prof_w, prof_par)
        for q in range(ns):
            yt[q] = y[q] + dt * k3[q]
        rhs_a(t + dt, yt, k4, aux_d, wk,
              J, cabs, s_i, s_j, s_k, s_c, d_i, d_j, d_p, a_c, a_p,
              e_cyl, e_phase, e_tab, e_par, g_par, l_i, l_p, x_i, x_p, prof_t, prof_w, prof_par)
        for q in range(ns):
            y[q] += dt / 6.0 * (k1[q] + 2.0 * k2[q] + 2.0 * k3[q] + k4[q])
        t = t0 + (step + 1) * dt
    for q in range(ns):
        if not math.isfinite(y[q]):
            return 1, t
    return 0, t


@nb.njit(cache=True)
def rhs_vector(t, y, P, n_aux):
    """Allocate-and-return form of :func:`rhs` for scipy's solve_ivp (benchmarks, tests)."""
    dy = np.empty(y.shape[0])
    aux = np.empty(n_aux)
    n = P[0].shape[0]
    wk = np.empty(2 * n + 3 * P[9].shape[0] + 1)
    rhs(t, y, dy, aux, wk, P)
    return dy


# ---------------------------------------------------------------------------------------------
# Stormer-Verlet (kick-drift-kick), one right-hand side per step, second order.  The linear
# dampers (shafts, absolute) are integrated by the trapezoidal rule - explicit in the first
# half-kick, implicit in the second, through the precomputed B = (I + h/2 M0^-1 C)^-1 - so
# that the step limit is the undamped leapfrog one, dt < 2 / omega_max, whatever the damping
# of the stiff crank modes.  Velocity-dependent nonlinear forces (DMF, Bouc-Wen, pendulum)
# use a predicted velocity.  Per step, a = a_nl - M0^-1 C V:
#   V+ = V + h/2 a(V)            X' = X + h V+           Z* = Z + h g
#   V* = V+ + h/2 a  (predicted) a', g' = f(t + h, X', V*, Z*),  a_nl' = a' + M0^-1 C V*
#   V' = B (V+ + h/2 a_nl')      Z' = Z + h/2 (g + g')
# Positions X = (q, phi), velocities V = (w, phi'), first-order states Z = (z, governor).
# M0 holds each inertia plus its absorbers' effective inertia at phi = 0.
# ---------------------------------------------------------------------------------------------
@nb.njit(cache=True, error_model='numpy', inline='always')
def linear_damping(y, out, cabs, s_i, s_j, s_c, inv_m0):
    """out = M0^-1 C w: the (positive) deceleration of every inertia by the linear dampers."""
    n = _nn(cabs.shape[0])
    for k in range(n):
        out[k] = cabs[k] * y[n + k]
    for k in range(s_i.shape[0]):
        a = _nn(s_i[k])
        b = _nn(s_j[k])
        tq = s_c[k] * (y[n + a] - y[n + b])
        out[a] += tq
        out[b] -= tq
    for k in range(n):
        out[k] *= inv_m0[k]


@nb.njit(cache=True, error_model='numpy', inline='always')
def swing_kick_drift(y, f, vh, z0, g0, n, na_, i_z, h):
    """The explicit part both fixed-step schemes share: kick + drift of the pendulum swings
    (phi, phi'), an Euler predictor for the first-order states (z, governor) from ``i_z`` on,
    whose start values and rates are kept in z0, g0 for the trapezoidal corrector."""
    for k in range(na_):
        p = 2 * n + k
        v = p + na_
        vh[v] = y[v] + 0.5 * h * f[v]
        y[p] += h * vh[v]
        y[v] = vh[v] + 0.5 * h * f[v]
    for q in range(i_z, y.shape[0]):
        z0[q] = y[q]
        g0[q] = f[q]
        y[q] = z0[q] + h * f[q]


@nb.njit(cache=True, error_model='numpy', _nrt=False)
def integrate_verlet(y, t0, dt, n_steps, stride, w_max, out_t, out_y, out_a, out_aux, P,
                     B, inv_m0, work):
    """Same contract as :func:`integrate`, with the Stormer-Verlet scheme above."""
    (J, cabs, s_i, s_j, s_k, s_c, d_i, d_j, d_p, a_c, a_p, e_cyl, e_phase, e_tab, e_par,
     g_par, l_i, l_p, x_i, x_p, prof_t, prof_w, prof_par) = P
    ns = _nn(y.shape[0])
    n = _nn(J.shape[0])
    na_ = _nn(a_c.shape[0])
    i_z = 2 * n + 2 * na_
    f = work[0, :ns]
    vh = work[1, :ns]
    z0 = work[2, :ns]
    g0 = work[3, :ns]
    d0 = work[4, :n]
    d1 = work[5, :n]
    r = work[6, :n]
    aux = work[7, :out_aux.shape[1]]
    wk = work[8, :2 * n + 3 * na_ + 1]
    h = dt
    t = t0
    rhs_a(t, y, f, aux, wk,
              J, cabs, s_i, s_j, s_k, s_c, d_i, d_j, d_p, a_c, a_p,
              e_cyl, e_phase, e_tab, e_par, g_par, l_i, l_p, x_i, x_p, prof_t, prof_w, prof_par)
    row = 0
    n_rows = out_t.shape[0]
    for step in range(n_steps):
        if step % stride == 0 and row < n_rows:
            status = store_row(row, t, y, f, aux, n, w_max, out_t, out_y, out_a, out_aux)
            if status:
                return status, t
            row += 1
        # kick + drift: inertias (q, w) then swings (phi, phi')
        for q in range(n):
            vh[q] = y[n + q] + 0.5 * h * f[n + q]
            y[q] += h * vh[q]
            y[n + q] = vh[q] + 0.5 * h * f[n + q]
        swing_kick_drift(y, f, vh, z0, g0, n, na_, i_z, h)
        t = t0 + (step + 1) * h
        rhs_a(t, y, f, aux, wk,
              J, cabs, s_i, s_j, s_k, s_c, d_i, d_j, d_p, a_c, a_p,
              e_cyl, e_phase, e_tab, e_par, g_par, l_i, l_p, x_i, x_p, prof_t, prof_w, prof_par)
        # second half-kick, linear damping implicit
        linear_damping(y, d0, cabs, s_i, s_j, s_c, inv_m0)
        for q in range(n):
            r[q] = vh[q] + 0.5 * h * (f[n + q] + d0[q])
        for q in range(n):
            acc = 0.0
            for c in range(n):
                acc += B[q, c] * r[c]
            y[n + q] = acc
        linear_damping(y, d1, cabs, s_i, s_j, s_c, inv_m0)
        for q in range(n):
            f[n + q] += d0[q] - d1[q]         # the acceleration at the corrected velocity
        for k in range(na_):
            v = 2 * n + na_ + k
            c = _nn(a_c[k])
            # the swing sees the carrier's corrected acceleration: phi'' = (G2 - M12 a) / M22
            f[v] -= wk[2 * n + 3 * k] / wk[2 * n + 3 * k + 1] * (d0[c] - d1[c])
            y[v] = vh[v] + 0.5 * h * f[v]
        for q in range(i_z, ns):
            y[q] = z0[q] + 0.5 * h * (g0[q] + f[q])
    for q in range(ns):
        if not math.isfinite(y[q]):
            return 1, t
    return 0, t


# ---------------------------------------------------------------------------------------------
# Exponential integrator (docs/model.md section 10).  The linear shaft subsystem - shaft
# stiffnesses K and dampers c, absolute dampers, constant inertias M0 (each inertia plus its
# absorbers' effective inertia at phi = 0) - is propagated exactly over the fixed step h:
#   x = (q, w),  x' = L x + B g,  L = [[0, I], [-M0^-1 K, -M0^-1 C]],  B = [0; I]
# with everything else (engine, governor, DMF, Bouc-Wen, pendulums, loads, the phi-dependent
# part of the carrier's inertia) in the remainder acceleration g = a(t, y) + M0^-1 (K q + C w).
# Per step (exponential trapezoid with a lagged remainder, one right-hand side):
#   x*  = E x + P1 g_n                     E = exp(hL), P1 = h phi1(hL) B (constant g)
#   swings: Verlet kick-drift (as above);  Z* = Z + h g_Z
#   f'  = f(t + h, x*, phi', phi'*, Z*);  g' = f'_w + M0^-1 (K q* + C w*)
#   x'  = x* + P2 (g' - g_n)              P2 = h phi2(hL) B (g linear in t over the step)
#   the stored acceleration a' = f'_w - M0^-1 (K dx_q + C dx_w), dx = x' - x* (exact in the
#   linear part); swings phi'' corrected for it and kicked; Z' = Z + h/2 (g_Z + g_Z').
# E, P1, P2 are precomputed per connected component of the shaft graph (dense blocks).
# ---------------------------------------------------------------------------------------------
@nb.njit(cache=True, error_model='numpy', inline='always')
def linear_accel(q, w, out, cabs, s_i, s_j, s_k, s_c, inv_m0):
    """out = M0^-1 (K q + C w) (the restoring deceleration of the linear shaft subsystem) for
    angles ``q`` and speeds ``w`` (length-N views)."""
    n = _nn(cabs.shape[0])
    for k in range(n):
        out[k] = cabs[k] * w[k]
    for k in range(s_i.shape[0]):
        a = _nn(s_i[k])
        b = _nn(s_j[k])
        tq = s_k[k] * (q[a] - q[b]) + s_c[k] * (w[a] - w[b])
        out[a] += tq
        out[b] -= tq
    for k in range(n):
        out[k] *= inv_m0[k]


@nb.njit(cache=True, error_model='numpy', fastmath={'reassoc', 'contract'}, inline='always')
def _block_apply(mat, off, rows, cols, v, out):
    """out[0:rows] = M v, M dense row-major at mat[off:off + rows * cols]."""
    for r in range(rows):
        acc = 0.0
        base = off + r * cols
        for c in range(cols):
            acc += mat[base + c] * v[c]
        out[r] = acc


@nb.njit(cache=True, error_model='numpy', _nrt=False)
def integrate_exp(y, t0, dt, n_steps, stride, w_max, out_t, out_y, out_a, out_aux, P,
                  inv_m0, c_ptr, c_idx, m_ptr, mats, cy_comp, r_ptr, w_ptr, cmats, lk_i, lk_j,
                  lk_k, lk_c, work):
    """Same contract as :func:`integrate`, with the exponential scheme above.

    Component k holds inertias c_idx[c_ptr[k]:c_ptr[k+1]] (m of them); its matrices sit in
    ``mats`` from m_ptr[k]: [E | P1] (2m x 3m, columns q, w, g of the block), then P2 (2m x m).
    Cylinder c (in component cy_comp[c]): ``cmats`` from r_ptr[c] holds, per sub-point
    s = 1, 2, 3 (tau = s h / 3), the q- and w-rows of [E(tau) | P1(tau)] (2 x 3m), and from
    w_ptr[c] the weights W_s (3 x 2m) of its torque's cubic over the step.  The linear
    couplings (lk_i, lk_j, lk_k, lk_c) are the shafts.
    """
    (J, cabs, s_i, s_j, s_k, s_c, d_i, d_j, d_p, a_c, a_p, e_cyl, e_phase, e_tab, e_par,
     g_par, l_i, l_p, x_i, x_p, prof_t, prof_w, prof_par) = P
    ns = _nn(y.shape[0])
    n = _nn(J.shape[0])
    na_ = _nn(a_c.shape[0])
    nc = c_ptr.shape[0] - 1
    ncy = e_cyl.shape[0] if e_par[0] > 0.0 and cmats.shape[0] > 1 else 0
    i_z = 2 * n + 2 * na_
    f = work[0, :ns]
    g = work[1, :n]
    gn = work[2, :n]
    lin = work[3, :n]
    dq = work[4, :n]
    dw = work[5, :n]
    vh = work[6, :ns]
    z0 = work[7, :ns]
    g0 = work[8, :ns]
    dr = work[9, :n]
    te = work[10, :n]       # engine part of the remainder acceleration, per inertia
    for q in range(n):
        te[q] = 0.0
    mmax = 1
    for k in range(nc):
        mmax = max(mmax, c_ptr[k + 1] - c_ptr[k])
    v = work[11, :3 * mmax]
    o = work[12, :2 * mmax]
    aux = work[13, :out_aux.shape[1]]
    wk = work[14, :2 * n + 3 * na_ + 1]
    h = dt
    t = t0
    rhs_a(t, y, f, aux, wk,
          J, cabs, s_i, s_j, s_k, s_c, d_i, d_j, d_p, a_c, a_p,
          e_cyl, e_phase, e_tab, e_par, g_par, l_i, l_p, x_i, x_p, prof_t, prof_w, prof_par)
    linear_accel(y[:n], y[n:2 * n], lin, cabs, lk_i, lk_j, lk_k, lk_c, inv_m0)
    for q in range(n):
        g[q] = f[n + q] + lin[q]
    for c in range(ncy):
        i = e_cyl[c]
        te[i] = cyl_torque(y[i] - e_phase[c], y[n + i], aux[0], e_tab, e_par) * inv_m0[i]
    row = 0
    n_rows = out_t.shape[0]
    for step in range(n_steps):
        if step % stride == 0 and row < n_rows:
            status = store_row(row, t, y, f, aux, n, w_max, out_t, out_y, out_a, out_aux)
            if status:
                return status, t
            row += 1
        imep = aux[0]
        # linear part exact, remainder constant over the step: x* = E x + P1 g, then the
        # engine torque as a cubic in t through sub-points predicted the same way
        for k in range(nc):
            a0 = c_ptr[k]
            m = c_ptr[k + 1] - a0
            # angles relative to the block's first one: E maps a rigid rotation onto itself,
            # and applied to the large absolute angles its rounding would be felt as twist
            q_ref = y[_nn(c_idx[a0])]
            for j in range(m):
                i = _nn(c_idx[a0 + j])
                v[j] = y[i] - q_ref
                v[m + j] = y[n + i]
                v[2 * m + j] = g[i]
            _block_apply(mats, _nn(m_ptr[k]), 2 * m, 3 * m, v, o)
            for c in range(ncy):
                if cy_comp[c] != k:
                    continue
                i = e_cyl[c]
                for sp in range(3):
                    base = r_ptr[c] + 2 * sp * 3 * m
                    th = q_ref
                    wc = 0.0
                    for j in range(3 * m):
                        th += cmats[base + j] * v[j]
                        wc += cmats[base + 3 * m + j] * v[j]
                    d = (cyl_torque(th - e_phase[c], wc, imep, e_tab, e_par) * inv_m0[i]
                         - te[i])
                    wb = w_ptr[c] + sp * 2 * m
                    for j in range(2 * m):
                        o[j] += cmats[wb + j] * d
            for j in range(m):
                i = _nn(c_idx[a0 + j])
                y[i] = o[j] + q_ref
                y[n + i] = o[m + j]
        # swings: kick + drift; first-order states: Euler predictor
        swing_kick_drift(y, f, vh, z0, g0, n, na_, i_z, h)
        t = t0 + (step + 1) * h
        rhs_a(t, y, f, aux, wk,
              J, cabs, s_i, s_j, s_k, s_c, d_i, d_j, d_p, a_c, a_p,
              e_cyl, e_phase, e_tab, e_par, g_par, l_i, l_p, x_i, x_p, prof_t, prof_w,
              prof_par)
        linear_accel(y[:n], y[n:2 * n], lin, cabs, lk_i, lk_j, lk_k, lk_c, inv_m0)
        for q in range(n):
            gn[q] = f[n + q] + lin[q]
        # the rest of the remainder linear in t over the step: x' = x* + P2 (r' - r),
        # r = g minus its engine part (which the cubic above carried)
        for q in range(n):
            dr[q] = gn[q] - g[q] + te[q]
        for c in range(ncy):
            i = e_cyl[c]
            te[i] = cyl_torque(y[i] - e_phase[c], y[n + i], aux[0], e_tab, e_par) * inv_m0[i]
        for q in range(n):
            dr[q] -= te[q]
        for k in range(nc):
            a0 = c_ptr[k]
            m = c_ptr[k + 1] - a0
            for j in range(m):
                i = _nn(c_idx[a0 + j])
                v[j] = dr[i]
            _block_apply(mats, _nn(m_ptr[k]) + 6 * m * m, 2 * m, m, v, o)
            for j in range(m):
                i = _nn(c_idx[a0 + j])
                dq[i] = o[j]
                dw[i] = o[m + j]
                y[i] += o[j]
                y[n + i] += o[m + j]
        # the acceleration at the corrected state (its linear part exact)
        linear_accel(dq, dw, lin, cabs, lk_i, lk_j, lk_k, lk_c, inv_m0)
        for q in range(n):
            f[n + q] -= lin[q]
            g[q] = gn[q]
        for k in range(na_):
            vv = 2 * n + na_ + k
            c = _nn(a_c[k])
            f[vv] += wk[2 * n + 3 * k] / wk[2 * n + 3 * k + 1] * lin[c]
            y[vv] = vh[vv] + 0.5 * h * f[vv]
        for q in range(i_z, ns):
            y[q] = z0[q] + 0.5 * h * (g0[q] + f[q])
    for q in range(ns):
        if not math.isfinite(y[q]):
            return 1, t
    return 0, t


# ---------------------------------------------------------------------------------------------
# Exponential RK4 (Cox & Matthews, ETDRK4; docs/model.md section 10).  The same split as the
# exponential trapezoid above - the linear shaft subsystem x = (q, w) of each shaft component
# exact, x' = L x + B g, everything else in the remainder acceleration g - but fourth order
# in the remainder, four right-hand sides per step.  With E2 = exp(hL/2), Q = (h/2)
# phi1(hL/2) B, E = exp(hL) and Pk = h phik(hL) B:
#   a  = E2 x + Q g(u)                      b  = E2 x + Q g(a)
#   c  = E2 a + Q (2 g(b) - g(u))  =  E x + (E2 Q - Q) g(u) + 2 Q g(b)
#   x' = E x + F1 g(u) + F2 (g(a) + g(b)) + F3 g(c),
#   F1 = P1 - 3 P2 + 4 P3,  F2 = 2 (P2 - 2 P3),  F3 = 4 P3 - P2.
# The other states (pendulum swings, Bouc-Wen, governor) have L = 0, where the scheme is
# the classic RK4.  g is zero but on the "active" inertias (engine cylinders, DMF ends,
# absorber carriers, loads, external torques): the matrices acting on g keep only their
# columns.  Per component k (m inertias c_idx[c_ptr[k]:], p active ones a_idx[a_ptr[k]:])
# the matrices sit column-major in ``mats`` from m_ptr[k]: [E2; E] (4m x 2m), Q (2m x p),
# [E2 Q - Q | 2 Q] (2m x 2p), [F1 | F2 | F3] (2m x 3p).
# ---------------------------------------------------------------------------------------------
@nb.njit(cache=True, error_model='numpy', fastmath={'reassoc', 'contract'}, inline='always')
def _cols_apply(mat, off, rows, cols, v, out):
    """out[0:rows] += M v, M dense column-major at mat[off:off + rows * cols] (a column at a
    time: the inner loop has no reduction and vectorises, unlike a row's dot product; on
    a view of the column, whose index from range() needs no wrap-around check, 4-6 x faster
    than indexing ``mat`` itself)."""
    for c in range(cols):
        vc = v[c]
        col = mat[off + c * rows:off + (c + 1) * rows]
        for r in range(rows):
            out[r] += col[r] * vc


@nb.njit(cache=True, error_model='numpy', inline='always')
def rem_a(t, y, dy, g, aux, wk, J, cabs, d_i, d_j, d_p, a_c, a_p, e_cyl, e_phase, e_tab,
          e_par, g_par, l_i, l_p, x_i, x_p, prof_t, prof_w, prof_par, R):
    """The remainder acceleration g = a + M0^-1 (K q + C w) of the active inertias only,
    g[j] at inertia a_idx[j], and the rates of the states outside the shaft subsystem
    (dy[2N:]); aux as :func:`rhs_a`.  On an active inertia without an absorber the effective
    mass is M0, so the shaft and absolute-damper torques that rhs_a adds and the linear part
    then removes cancel: g is the other torques / J.  On absorber carrier cr_i[r] (g at
    position cr_pos[r]) the effective mass depends on phi: its linear torque T_lin (absolute
    damper, its shafts cs_ptr[r]:cs_ptr[r + 1] to cs_o with cs_k, cs_c) enters, its
    acceleration (T - T_lin) / M goes to acar[r] and dy[N + c], g = that + T_lin / M0.
    R = (inv_m0, a_idx, acar, cr_i, cr_pos, cs_ptr, cs_o, cs_k, cs_c): one tuple, as a call
    of more than 30 arguments compiles to f(*args), which numba does not inline."""
    inv_m0, a_idx, acar, cr_i, cr_pos, cs_ptr, cs_o, cs_k, cs_c = R
    n = _nn(J.shape[0])
    na = _nn(a_c.shape[0])
    for j in range(a_idx.shape[0]):
        i = _nn(a_idx[j])
        wk[i] = 0.0
        wk[n + i] = J[i]
    _drive(t, y, dy, aux, wk, n, na, d_i.shape[0], e_cyl, e_phase, e_tab, e_par, g_par, l_i,
           l_p, prof_t, prof_w, prof_par)
    _couplings(t, y, dy, aux, wk, n, na, d_i, d_j, d_p, l_i, l_p, x_i, x_p)
    _absorbers(y, dy, wk, n, a_c, a_p)
    for j in range(a_idx.shape[0]):
        i = _nn(a_idx[j])
        g[j] = wk[i] * inv_m0[i]
    for r in range(cr_i.shape[0]):
        c = _nn(cr_i[r])
        tl = cabs[c] * y[n + c]
        for s in range(cs_ptr[r], cs_ptr[r + 1]):
            o = _nn(cs_o[s])
            tl += cs_k[s] * (y[c] - y[o]) + cs_c[s] * (y[n + c] - y[n + o])
        ac = (wk[c] - tl) / wk[n + c]
        acar[r] = ac
        dy[n + c] = ac
        g[_nn(cr_pos[r])] = ac + tl * inv_m0[c]
    o12 = 2 * n
    i_phid = 2 * n + na
    for k in range(na):
        dy[i_phid + k] = ((wk[o12 + 3 * k + 2] - wk[o12 + 3 * k] * dy[n + _nn(a_c[k])])
                          / wk[o12 + 3 * k + 1])


@nb.njit(cache=True, error_model='numpy', _nrt=False)
def integrate_etd4(y, t0, dt, n_steps, stride, w_max, out_t, out_y, out_a, out_aux, P,
                   inv_m0, c_ptr, c_idx, a_ptr, a_idx, m_ptr, mats, lk_i, lk_j, lk_k, lk_c,
                   cr_i, cr_pos, cs_ptr, cs_o, cs_k, cs_c, work):
    """Same contract as :func:`integrate`, with the exponential RK4 above.  The stages
    evaluate only the remainder (:func:`rem_a`); a stored row's acceleration is g minus the
    linear part at the stored state (the carriers' own)."""
    (J, cabs, s_i, s_j, s_k, s_c, d_i, d_j, d_p, a_c, a_p, e_cyl, e_phase, e_tab, e_par,
     g_par, l_i, l_p, x_i, x_p, prof_t, prof_w, prof_par) = P
    ns = _nn(y.shape[0])
    n = _nn(J.shape[0])
    na_ = _nn(a_c.shape[0])
    nc = c_ptr.shape[0] - 1
    i_s = 2 * n                 # first state outside the shaft subsystem
    n_act = _nn(a_idx.shape[0])
    f = work[0, :ns]
    yt = work[1, :ns]
    acc = work[2, :ns]          # RK4 sum of the other states' rates
    gu = work[3, :n_act]        # g(u) of the active inertias
    gab = work[4, :n_act]       # g(a), then g(a) + g(b)
    gb = work[5, :n_act]        # g(b), then g(c)
    lin = work[6, :n]
    ex = work[7, :4 * n]        # [E2 x; E x] per block (block order, angles relative)
    mmax = 1
    for k in range(nc):
        mmax = max(mmax, c_ptr[k + 1] - c_ptr[k])
    v = work[8, :3 * mmax]
    o = work[9, :4 * mmax]
    qr = work[10, :nc]          # each block's first angle at the start of the step
    aux = work[11, :out_aux.shape[1]]
    aux_d = work[12, :out_aux.shape[1]]
    wk = work[13, :2 * n + 3 * na_ + 1]
    acar = work[14, :cr_i.shape[0]]     # the carriers' accelerations
    R = (inv_m0, a_idx, acar, cr_i, cr_pos, cs_ptr, cs_o, cs_k, cs_c)
    h = dt
    h2 = 0.5 * dt
    t = t0
    row = 0
    n_rows = out_t.shape[0]
    for step in range(n_steps):
        # stage u
        rem_a(t, y, f, gu, aux, wk, J, cabs, d_i, d_j, d_p, a_c, a_p, e_cyl, e_phase, e_tab,
              e_par, g_par, l_i, l_p, x_i, x_p, prof_t, prof_w, prof_par, R)
        if step % stride == 0 and row < n_rows:
            # the full acceleration a = g - M0^-1 (K q + C w); the carriers' from rem_a
            linear_accel(y[:n], y[n:2 * n], lin, cabs, lk_i, lk_j, lk_k, lk_c, inv_m0)
            for q in range(n):
                f[n + q] = -lin[q]
            for j in range(n_act):
                f[n + _nn(a_idx[j])] += gu[j]
            for r in range(cr_i.shape[0]):
                f[n + _nn(cr_i[r])] = acar[r]
            status = store_row(row, t, y, f, aux, n, w_max, out_t, out_y, out_a, out_aux)
            if status:
                return status, t
            row += 1
        for k in range(nc):
            a0 = _nn(c_ptr[k])
            m = _nn(c_ptr[k + 1] - a0)
            p0 = _nn(a_ptr[k])
            p = _nn(a_ptr[k + 1] - p0)
            # angles relative to the block's first one: E maps a rigid rotation onto itself,
            # and applied to the large absolute angles its rounding would be felt as twist
            q_ref = y[_nn(c_idx[a0])]
            qr[k] = q_ref
            for j in range(m):
                i = _nn(c_idx[a0 + j])
                v[j] = y[i] - q_ref
                v[m + j] = y[n + i]
            for j in range(4 * m):
                o[j] = 0.0
            _cols_apply(mats, _nn(m_ptr[k]), 4 * m, 2 * m, v, o)           # [E2 x; E x]
            for j in range(4 * m):
                ex[4 * a0 + j] = o[j]
            _cols_apply(mats, _nn(m_ptr[k]) + 8 * m * m, 2 * m, p, gu[p0:], o)   # + Q g(u)
            for j in range(m):
                i = _nn(c_idx[a0 + j])
                yt[i] = o[j] + q_ref
                yt[n + i] = o[m + j]
        for q in range(i_s, ns):
            acc[q] = f[q]
            yt[q] = y[q] + h2 * f[q]
        # stage a
        rem_a(t + h2, yt, f, gab, aux_d, wk, J, cabs, d_i, d_j, d_p, a_c, a_p, e_cyl, e_phase,
              e_tab, e_par, g_par, l_i, l_p, x_i, x_p, prof_t, prof_w, prof_par, R)
        for k in range(nc):
            a0 = _nn(c_ptr[k])
            m = _nn(c_ptr[k + 1] - a0)
            p0 = _nn(a_ptr[k])
            p = _nn(a_ptr[k + 1] - p0)
            for j in range(2 * m):
                o[j] = ex[4 * a0 + j]
            _cols_apply(mats, _nn(m_ptr[k]) + 8 * m * m, 2 * m, p, gab[p0:], o)  # E2 x + Q g(a)
            for j in range(m):
                i = _nn(c_idx[a0 + j])
                yt[i] = o[j] + qr[k]
                yt[n + i] = o[m + j]
        for q in range(i_s, ns):
            acc[q] += 2.0 * f[q]
            yt[q] = y[q] + h2 * f[q]
        # stage b
        rem_a(t + h2, yt, f, gb, aux_d, wk, J, cabs, d_i, d_j, d_p, a_c, a_p, e_cyl, e_phase,
              e_tab, e_par, g_par, l_i, l_p, x_i, x_p, prof_t, prof_w, prof_par, R)
        for k in range(nc):
            a0 = _nn(c_ptr[k])
            m = _nn(c_ptr[k + 1] - a0)
            p0 = _nn(a_ptr[k])
            p = _nn(a_ptr[k + 1] - p0)
            for j in range(p):
                v[j] = gu[p0 + j]
                v[p + j] = gb[p0 + j]
                gab[p0 + j] += gb[p0 + j]                             # g(a) + g(b)
            for j in range(2 * m):
                o[j] = ex[4 * a0 + 2 * m + j]
            # E x + (E2 Q - Q) g(u) + 2 Q g(b)
            _cols_apply(mats, _nn(m_ptr[k]) + 8 * m * m + 2 * m * p, 2 * m, 2 * p, v, o)
            for j in range(m):
                i = _nn(c_idx[a0 + j])
                yt[i] = o[j] + qr[k]
                yt[n + i] = o[m + j]
        for q in range(i_s, ns):
            acc[q] += 2.0 * f[q]
            yt[q] = y[q] + h * f[q]
        # stage c
        rem_a(t + h, yt, f, gb, aux_d, wk, J, cabs, d_i, d_j, d_p, a_c, a_p, e_cyl, e_phase,
              e_tab, e_par, g_par, l_i, l_p, x_i, x_p, prof_t, prof_w, prof_par, R)        # g(c)
        for k in range(nc):
            a0 = _nn(c_ptr[k])
            m = _nn(c_ptr[k + 1] - a0)
            p0 = _nn(a_ptr[k])
            p = _nn(a_ptr[k + 1] - p0)
            for j in range(p):
                v[j] = gu[p0 + j]
                v[p + j] = gab[p0 + j]
                v[2 * p + j] = gb[p0 + j]
            for j in range(2 * m):
                o[j] = ex[4 * a0 + 2 * m + j]
            _cols_apply(mats, _nn(m_ptr[k]) + 8 * m * m + 6 * m * p, 2 * m, 3 * p, v, o)  # x'
            for j in range(m):
                i = _nn(c_idx[a0 + j])
                y[i] = o[j] + qr[k]
                y[n + i] = o[m + j]
        for q in range(i_s, ns):
            y[q] += h / 6.0 * (acc[q] + f[q])
        t = t0 + (step + 1) * dt
    for q in range(ns):
        if not math.isfinite(y[q]):
            return 1, t
    return 0, t
