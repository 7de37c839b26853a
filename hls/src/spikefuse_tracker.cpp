/* spikefuse_tracker.cpp — the target tracker step, a port of spikefuse.fusion.kalman (the
 * functions keep the Python names; each follows its operations in their order). See
 * spikefuse_tracker.h for the interface, the fixed sizes and the precision.
 *
 * Runs once per epoch on the host side of the design; nothing here is pipelined.
 */
#include "spikefuse_tracker.h"

#include <math.h>

#ifndef M_PI
#define M_PI 3.14159265358979323846 /* math.pi */
#endif

namespace {

constexpr int N = TRACKER_STATE_DIM;
typedef double mat_t[TRACKER_STATE_DIM][TRACKER_STATE_DIM];

/* Python's max(a, b) for floats: b if b > a else a. */
inline double py_max(double a, double b) { return b > a ? b : a; }

inline sf_history_entry_t *entry(sf_tracker_state_t *s, int32_t k) {
    return &s->history[(s->head + k) % TRACKER_HISTORY];
}

inline const sf_history_entry_t *entry_c(const sf_tracker_state_t *s, int32_t k) {
    return &s->history[(s->head + k) % TRACKER_HISTORY];
}

void copy_mat(const mat_t a, mat_t out) {
    for (int i = 0; i < N; ++i)
        for (int j = 0; j < N; ++j)
            out[i][j] = a[i][j];
}

/* out = a @ b */
void matmul(const mat_t a, const mat_t b, mat_t out) {
    for (int i = 0; i < N; ++i)
        for (int j = 0; j < N; ++j) {
            double acc = 0.0;
            for (int k = 0; k < N; ++k)
                acc = acc + a[i][k] * b[k][j];
            out[i][j] = acc;
        }
}

/* out = a @ b.T */
void matmul_bt(const mat_t a, const mat_t b, mat_t out) {
    for (int i = 0; i < N; ++i)
        for (int j = 0; j < N; ++j) {
            double acc = 0.0;
            for (int k = 0; k < N; ++k)
                acc = acc + a[i][k] * b[j][k];
            out[i][j] = acc;
        }
}

/* np.linalg.solve for 2x2 (LAPACK gesv: LU with partial pivoting, the multiplier by the
 * pivot's reciprocal as getrf2 scales the column). */
void solve2(const double s[2][2], const double b[2], double x[2]) {
    double a00 = s[0][0], a01 = s[0][1], a10 = s[1][0], a11 = s[1][1];
    double b0 = b[0], b1 = b[1];
    if (fabs(a10) > fabs(a00)) {
        double t = a00; a00 = a10; a10 = t;
        t = a01; a01 = a11; a11 = t;
        t = b0; b0 = b1; b1 = t;
    }
    const double l = a10 * (1.0 / a00);
    const double u11 = a11 - l * a01;
    const double y1 = b1 - l * b0;
    x[1] = y1 / u11;
    x[0] = (b0 - x[1] * a01) / a00;
}

/* np.linalg.inv for 2x2 (gesv with the identity). */
void inv2(const double s[2][2], double out[2][2]) {
    const double e0[2] = {1.0, 0.0}, e1[2] = {0.0, 1.0};
    double c0[2], c1[2];
    solve2(s, e0, c0);
    solve2(s, e1, c1);
    out[0][0] = c0[0];
    out[1][0] = c0[1];
    out[0][1] = c1[0];
    out[1][1] = c1[1];
}

/* The larger eigenvalue of the symmetric [[a, b], [b, c]] (LAPACK dlae2). */
double max_eig_sym2(double a, double b, double c) {
    const double sm = a + c, df = a - c, adf = fabs(df), tb = b + b, ab = fabs(tb);
    double acmx, acmn;
    if (fabs(a) > fabs(c)) {
        acmx = a;
        acmn = c;
    } else {
        acmx = c;
        acmn = a;
    }
    double rt;
    if (adf > ab)
        rt = adf * sqrt(1.0 + (ab / adf) * (ab / adf));
    else if (adf < ab)
        rt = ab * sqrt(1.0 + (adf / ab) * (adf / ab));
    else
        rt = ab * sqrt(2.0);
    double rt1, rt2;
    if (sm < 0.0) {
        rt1 = 0.5 * (sm - rt);
        rt2 = (acmx / rt1) * acmn - (b / rt1) * b;
    } else if (sm > 0.0) {
        rt1 = 0.5 * (sm + rt);
        rt2 = (acmx / rt1) * acmn - (b / rt1) * b;
    } else {
        rt1 = 0.5 * rt;
        rt2 = -0.5 * rt;
    }
    return rt1 > rt2 ? rt1 : rt2;
}

/* TrackerConfig.noise_px("cnn", box_px) (event measurements come with their sigma). */
double cnn_noise_px(double box_px, const sf_tracker_config_t *cfg) {
    return py_max(cfg->cnn_noise_floor_px, cfg->cnn_noise_box_frac * box_px);
}

/* motion.motion_field at one point. */
void motion_field(double x_px, double y_px, const sf_camera_t *cam, const sf_ego_t *ego,
                  double *u_out, double *v_out) {
    const double *w = ego->omega;
    const double xb = (x_px - cam->cx) / cam->fx;
    const double yb = (y_px - cam->cy) / cam->fy;
    double u = xb * yb * w[0] - (1.0 + xb * xb) * w[1] + yb * w[2];
    double v = (1.0 + yb * yb) * w[0] - xb * yb * w[1] - xb * w[2];
    if (ego->has_translation) {
        const double *t = ego->velocity;
        const double z = ego->depth_m;
        const bool known = isfinite(z) && z > 0.0;
        const double inv_z = known ? 1.0 / z : 0.0;
        u = u + (-t[0] + xb * t[2]) * inv_z;
        v = v + (-t[1] + yb * t[2]) * inv_z;
    }
    *u_out = cam->fx * u;
    *v_out = cam->fy * v;
}

/* motion.rotational_flow_jacobian. */
void rotational_flow_jacobian(double x_px, double y_px, const sf_camera_t *cam,
                              const double w[3], double jac[2][2]) {
    const double xb = (x_px - cam->cx) / cam->fx;
    const double yb = (y_px - cam->cy) / cam->fy;
    const double du_dxb = yb * w[0] - 2.0 * xb * w[1];
    const double du_dyb = xb * w[0] + w[2];
    const double dv_dxb = -yb * w[1] - w[2];
    const double dv_dyb = 2.0 * yb * w[0] - xb * w[1];
    jac[0][0] = du_dxb;
    jac[0][1] = du_dyb * cam->fx / cam->fy;
    jac[1][0] = dv_dxb * cam->fy / cam->fx;
    jac[1][1] = dv_dyb;
}

/* _transition */
void transition(double dt, int model, mat_t f) {
    for (int i = 0; i < N; ++i)
        for (int j = 0; j < N; ++j)
            f[i][j] = i == j ? 1.0 : 0.0;
    f[0][2] = f[1][3] = dt;
    if (model == 1) {
        f[0][4] = f[1][5] = 0.5 * dt * dt;
        f[2][4] = f[3][5] = dt;
    } else {
        f[4][4] = f[5][5] = 0.0;
    }
}

/* _process_noise */
void process_noise(double dt, int model, const sf_tracker_config_t *cfg, mat_t q) {
    for (int i = 0; i < N; ++i)
        for (int j = 0; j < N; ++j)
            q[i][j] = 0.0;
    if (model == 1) {
        const double s = cfg->ca_jerk_psd;
        const double blk[3][3] = {
            {s * (pow(dt, 5) / 20), s * (pow(dt, 4) / 8), s * (pow(dt, 3) / 6)},
            {s * (pow(dt, 4) / 8), s * (pow(dt, 3) / 3), s * (pow(dt, 2) / 2)},
            {s * (pow(dt, 3) / 6), s * (pow(dt, 2) / 2), s * dt}};
        const int idx[2][3] = {{0, 2, 4}, {1, 3, 5}};
        for (int axis = 0; axis < 2; ++axis)
            for (int a = 0; a < 3; ++a)
                for (int b = 0; b < 3; ++b)
                    q[idx[axis][a]][idx[axis][b]] = blk[a][b];
    } else {
        const double s = cfg->cv_accel_psd;
        const double blk[2][2] = {{s * (pow(dt, 3) / 3), s * (pow(dt, 2) / 2)},
                                  {s * (pow(dt, 2) / 2), s * dt}};
        const int idx[2][2] = {{0, 2}, {1, 3}};
        for (int axis = 0; axis < 2; ++axis)
            for (int a = 0; a < 2; ++a)
                for (int b = 0; b < 2; ++b)
                    q[idx[axis][a]][idx[axis][b]] = blk[a][b];
    }
}

/* combine */
void combine(const sf_gaussians_t *est, double x[N], mat_t p) {
    for (int i = 0; i < N; ++i)
        x[i] = 0.0;
    for (int j = 0; j < est->n_models; ++j)
        for (int i = 0; i < N; ++i)
            x[i] = x[i] + est->mu[j] * est->x[j][i];
    for (int a = 0; a < N; ++a)
        for (int b = 0; b < N; ++b)
            p[a][b] = 0.0;
    for (int j = 0; j < est->n_models; ++j) {
        double d[N];
        for (int i = 0; i < N; ++i)
            d[i] = est->x[j][i] - x[i];
        for (int a = 0; a < N; ++a)
            for (int b = 0; b < N; ++b)
                p[a][b] = p[a][b] + est->mu[j] * (est->P[j][a][b] + d[a] * d[b]);
    }
}

/* predict (out may alias est). */
void predict(const sf_gaussians_t *est, double dt_s, const sf_ego_t *ego,
             const sf_camera_t *cam, const sf_tracker_config_t *cfg, sf_gaussians_t *out) {
    if (dt_s <= 0) {
        if (out != est)
            *out = *est;
        return;
    }
    const int m = est->n_models;
    double xs[TRACKER_MODELS][N];
    mat_t ps[TRACKER_MODELS];
    double mu[TRACKER_MODELS] = {0.0, 0.0};
    if (m == 2) {
        const double p = 1.0 - exp(-dt_s / cfg->mode_sojourn_s);
        const double pi[2][2] = {{1.0 - p, p}, {p, 1.0 - p}};
        double c[2];
        for (int j = 0; j < 2; ++j)
            c[j] = pi[0][j] * est->mu[0] + pi[1][j] * est->mu[1];
        for (int j = 0; j < 2; ++j) {
            double w[2];
            for (int i = 0; i < 2; ++i)
                w[i] = pi[i][j] * est->mu[i] / c[j];
            for (int k = 0; k < N; ++k)
                xs[j][k] = 0.0;
            for (int i = 0; i < 2; ++i)
                for (int k = 0; k < N; ++k)
                    xs[j][k] = xs[j][k] + w[i] * est->x[i][k];
            for (int a = 0; a < N; ++a)
                for (int b = 0; b < N; ++b)
                    ps[j][a][b] = 0.0;
            for (int i = 0; i < 2; ++i) {
                double d[N];
                for (int k = 0; k < N; ++k)
                    d[k] = est->x[i][k] - xs[j][k];
                for (int a = 0; a < N; ++a)
                    for (int b = 0; b < N; ++b)
                        ps[j][a][b] = ps[j][a][b] + w[i] * (est->P[i][a][b] + d[a] * d[b]);
            }
        }
        mu[0] = c[0];
        mu[1] = c[1];
    } else {
        for (int k = 0; k < N; ++k)
            xs[0][k] = est->x[0][k];
        copy_mat(est->P[0], ps[0]);
        mu[0] = est->mu[0];
    }
    sf_gaussians_t res;
    res.n_models = m;
    for (int j = 0; j < TRACKER_MODELS; ++j)
        res.mu[j] = j < m ? mu[j] : 0.0;
    for (int j = 0; j < m; ++j) {
        const int model = m == 2 ? j : 0;
        mat_t f;
        transition(dt_s, model, f);
        double u, v;
        motion_field(xs[j][0], xs[j][1], cam, ego, &u, &v);
        double jac[2][2];
        rotational_flow_jacobian(xs[j][0], xs[j][1], cam, ego->omega, jac);
        for (int a = 0; a < 2; ++a)
            for (int b = 0; b < 2; ++b)
                f[a][b] = f[a][b] + dt_s * jac[a][b];
        double x[N];
        for (int a = 0; a < N; ++a) {
            double acc = 0.0;
            for (int k = 0; k < N; ++k)
                acc = acc + f[a][k] * xs[j][k];
            x[a] = acc;
        }
        /* the flow's own first-order term (f @ x already holds dt*J*p; take it back out) */
        const double uv[2] = {u, v};
        for (int a = 0; a < 2; ++a) {
            const double jp = jac[a][0] * xs[j][0] + jac[a][1] * xs[j][1];
            x[a] = x[a] - dt_s * jp + dt_s * uv[a];
        }
        for (int k = 0; k < N; ++k)
            res.x[j][k] = x[k];
        mat_t fp, fpf, q;
        matmul(f, ps[j], fp);
        matmul_bt(fp, f, fpf);
        process_noise(dt_s, model, cfg, q);
        for (int a = 0; a < N; ++a)
            for (int b = 0; b < N; ++b)
                res.P[j][a][b] = fpf[a][b] + q[a][b];
    }
    for (int j = m; j < TRACKER_MODELS; ++j) {
        for (int k = 0; k < N; ++k)
            res.x[j][k] = 0.0;
        for (int a = 0; a < N; ++a)
            for (int b = 0; b < N; ++b)
                res.P[j][a][b] = 0.0;
    }
    *out = res;
}

/* innovation: the normalised innovation of the combined prediction. */
double innovation_d2(const sf_gaussians_t *est, const sf_measurement_t *z) {
    double x[N];
    mat_t p;
    combine(est, x, p);
    const double nu[2] = {z->x - x[0], z->y - x[1]};
    const double r = pow(z->sigma_px, 2);
    const double s[2][2] = {{p[0][0] + r * 1.0, p[0][1] + r * 0.0},
                            {p[1][0] + r * 0.0, p[1][1] + r * 1.0}};
    double sol[2];
    solve2(s, nu, sol);
    return nu[0] * sol[0] + nu[1] * sol[1];
}

/* update (out may alias est). */
void update(const sf_gaussians_t *est, const sf_measurement_t *z, sf_gaussians_t *out) {
    const int m = est->n_models;
    const double r2 = pow(z->sigma_px, 2);
    const double r[2][2] = {{r2 * 1.0, r2 * 0.0}, {r2 * 0.0, r2 * 1.0}};
    const double zp[2] = {z->x, z->y};
    sf_gaussians_t res = *est;
    double lik[TRACKER_MODELS] = {0.0, 0.0};
    for (int j = 0; j < m; ++j) {
        const double nu[2] = {zp[0] - est->x[j][0], zp[1] - est->x[j][1]};
        const double s[2][2] = {{est->P[j][0][0] + r[0][0], est->P[j][0][1] + r[0][1]},
                                {est->P[j][1][0] + r[1][0], est->P[j][1][1] + r[1][1]}};
        double si[2][2];
        inv2(s, si);
        double k[N][2];
        for (int a = 0; a < N; ++a)
            for (int c = 0; c < 2; ++c)
                k[a][c] = est->P[j][a][0] * si[0][c] + est->P[j][a][1] * si[1][c];
        for (int a = 0; a < N; ++a)
            res.x[j][a] = est->x[j][a] + (k[a][0] * nu[0] + k[a][1] * nu[1]);
        mat_t ikh; /* I - K H, H = [I2 0] */
        for (int a = 0; a < N; ++a)
            for (int b = 0; b < N; ++b) {
                const double kh = k[a][0] * (b == 0 ? 1.0 : 0.0) + k[a][1] * (b == 1 ? 1.0 : 0.0);
                ikh[a][b] = (a == b ? 1.0 : 0.0) - kh;
            }
        mat_t ip, ipi;
        matmul(ikh, est->P[j], ip);
        matmul_bt(ip, ikh, ipi);
        double kr[N][2];
        for (int a = 0; a < N; ++a)
            for (int c = 0; c < 2; ++c)
                kr[a][c] = k[a][0] * r[0][c] + k[a][1] * r[1][c];
        for (int a = 0; a < N; ++a)
            for (int b = 0; b < N; ++b) /* Joseph form */
                res.P[j][a][b] = ipi[a][b] + (kr[a][0] * k[b][0] + kr[a][1] * k[b][1]);
        const double det = s[0][0] * s[1][1] - s[0][1] * s[1][0];
        double sol[2];
        solve2(s, nu, sol);
        const double d2 = nu[0] * sol[0] + nu[1] * sol[1];
        lik[j] = exp(-0.5 * d2) / (2 * M_PI * sqrt(det));
    }
    double mu[TRACKER_MODELS];
    double total = 0.0;
    for (int j = 0; j < m; ++j) {
        mu[j] = est->mu[j] * lik[j];
        total = total + mu[j];
    }
    const bool keep = !(total > 0 && isfinite(total));
    for (int j = 0; j < m; ++j)
        res.mu[j] = keep ? est->mu[j] : mu[j] / total;
    *out = res;
}

/* new_track */
void new_track(const sf_measurement_t *z, const sf_tracker_config_t *cfg, sf_gaussians_t *out) {
    const int m = cfg->imm ? 2 : 1;
    out->n_models = m;
    const double var[N] = {pow(z->sigma_px, 2), pow(z->sigma_px, 2),
                           pow(cfg->init_velocity_std_px_s, 2),
                           pow(cfg->init_velocity_std_px_s, 2),
                           pow(cfg->init_accel_std_px_s2, 2), pow(cfg->init_accel_std_px_s2, 2)};
    for (int j = 0; j < TRACKER_MODELS; ++j) {
        for (int k = 0; k < N; ++k)
            out->x[j][k] = 0.0;
        for (int a = 0; a < N; ++a)
            for (int b = 0; b < N; ++b)
                out->P[j][a][b] = (j < m && a == b) ? var[a] : 0.0;
        out->mu[j] = 0.0;
    }
    for (int j = 0; j < m; ++j) {
        out->x[j][0] = z->x;
        out->x[j][1] = z->y;
    }
    out->P[0][4][4] = out->P[0][5][5] = 0.0;
    if (m == 2) {
        out->mu[0] = 0.5;
        out->mu[1] = 0.5;
    } else {
        out->mu[0] = 1.0;
    }
}

/* position_std_px */
double position_std(const sf_gaussians_t *est) {
    double x[N];
    mat_t p;
    combine(est, x, p);
    const double ev = max_eig_sym2(p[0][0], p[1][0], p[1][1]); /* eigvalsh: lower triangle */
    return sqrt(py_max(ev, 0.0));
}

/* _gated_update: est updated in place when z lies inside the gate of its source (is_event:
 * an event measurement, else a CNN detection); returns whether. */
bool gated_update(sf_gaussians_t *est, const sf_measurement_t *z,
                  const sf_tracker_config_t *cfg, bool is_event) {
    const double d2 = innovation_d2(est, z);
    if (d2 > (is_event ? cfg->event_gate_chi2 : cfg->gate_chi2))
        return false;
    update(est, z, est);
    return true;
}

/* _replay over the entries k0 .. count-1 from (has_start, start) at start_t, in place. The
 * first entry's CNN list is first_cnn[0 .. n_first-1] when first_cnn is given (written to it
 * on success); new_pos >= 0: that one of them is the new measurement, the only one gated.
 * Returns false, having written nothing, when the new one falls outside the gate (a failure
 * can only happen in the first entry, before anything is written). */
bool replay(sf_tracker_state_t *s, int32_t k0, bool has_start, const sf_gaussians_t *start,
            int64_t start_t, const sf_measurement_t *first_cnn, int32_t n_first,
            int32_t new_pos, const sf_camera_t *cam, const sf_tracker_config_t *cfg) {
    bool has = has_start;
    sf_gaussians_t est;
    if (has)
        est = *start;
    int64_t t = start_t;
    for (int32_t k = k0; k < s->count; ++k) {
        sf_history_entry_t *e = entry(s, k);
        const bool first = k == k0 && first_cnn != nullptr;
        const sf_measurement_t *cnn = first ? first_cnn : e->cnn;
        const int32_t n_cnn = first ? n_first : e->n_cnn;
        for (int32_t i = 0; i < n_cnn; ++i) {
            const sf_measurement_t *z = &cnn[i];
            if (!has) {
                new_track(z, cfg, &est);
                has = true;
            } else {
                predict(&est, (double)(z->t_us - t) * 1e-6, &e->ego, cam, cfg, &est);
                if (first && i == new_pos) {
                    if (!gated_update(&est, z, cfg, false))
                        return false;
                } else {
                    update(&est, z, &est);
                }
            }
            t = z->t_us;
        }
        bool used = false;
        if (has) {
            predict(&est, (double)(e->t_us - t) * 1e-6, &e->ego, cam, cfg, &est);
            if (e->has_event)
                used = gated_update(&est, &e->event, cfg, true);
        }
        t = e->t_us;
        if (first) {
            for (int32_t i = 0; i < n_first; ++i)
                e->cnn[i] = first_cnn[i];
            e->n_cnn = n_first;
        }
        e->has_estimate = has ? 1 : 0;
        if (has)
            e->est = est;
        e->event_used = used ? 1 : 0;
    }
    return true;
}

/* with_z's list: the entry's measurements (all, or those after z) and z, stably sorted by time
 * (Python's sorted(..., key=t_us)). Returns the length, -1 when it would not fit; *pos: z's
 * index. */
int32_t with_z(const sf_history_entry_t *e, const sf_measurement_t *z, bool keep_earlier,
               sf_measurement_t out[TRACKER_MAX_CNN], int32_t *pos) {
    sf_measurement_t tmp[TRACKER_MAX_CNN + 1];
    int32_t is_z[TRACKER_MAX_CNN + 1];
    int32_t n = 0;
    for (int32_t i = 0; i < e->n_cnn; ++i)
        if (keep_earlier || e->cnn[i].t_us > z->t_us) {
            is_z[n] = 0;
            tmp[n++] = e->cnn[i];
        }
    is_z[n] = 1;
    tmp[n++] = *z;
    if (n > TRACKER_MAX_CNN)
        return -1;
    for (int32_t i = 1; i < n; ++i) { /* stable insertion sort */
        const sf_measurement_t m = tmp[i];
        const int32_t f = is_z[i];
        int32_t k = i - 1;
        while (k >= 0 && tmp[k].t_us > m.t_us) {
            tmp[k + 1] = tmp[k];
            is_z[k + 1] = is_z[k];
            --k;
        }
        tmp[k + 1] = m;
        is_z[k + 1] = f;
    }
    for (int32_t i = 0; i < n; ++i) {
        out[i] = tmp[i];
        if (is_z[i])
            *pos = i;
    }
    return n;
}

enum Outcome { ACCEPTED, STALE, OUTSIDE, OVERFLOW };

/* _apply_detection */
Outcome apply_detection(sf_tracker_state_t *s, const sf_measurement_t *z,
                        const sf_camera_t *cam, const sf_tracker_config_t *cfg) {
    int32_t j = -1; /* the last step at or before the capture (times increase) */
    for (int32_t k = 0; k < s->count; ++k)
        if (entry(s, k)->t_us <= z->t_us)
            j = k;
    if (j < 0)
        return STALE;
    if (entry(s, j)->t_us == z->t_us && j >= 1)
        --j; /* a capture at a step's time belongs to the interval ending there */
    if (entry(s, j)->t_us == z->t_us) { /* at the history's first step */
        sf_history_entry_t *e0 = entry(s, 0);
        sf_gaussians_t base;
        bool ok;
        if (!e0->has_estimate) {
            new_track(z, cfg, &base);
            ok = true;
        } else {
            base = e0->est;
            ok = gated_update(&base, z, cfg, false);
        }
        const bool restart = !ok && s->outside_gate + 1 >= cfg->reacquire_after;
        if (!ok && !restart) {
            s->outside_gate += 1;
            return OUTSIDE;
        }
        if (restart)
            new_track(z, cfg, &base);
        e0->has_estimate = 1;
        e0->est = base;
        if (e0->n_cnn < TRACKER_MAX_CNN) /* never read again (replays start after it) */
            e0->cnn[e0->n_cnn++] = *z;
        replay(s, 1, true, &base, e0->t_us, nullptr, 0, -1, cam, cfg);
    } else {
        const sf_history_entry_t *ej = entry(s, j);
        const sf_history_entry_t *first = entry(s, j + 1);
        sf_measurement_t list[TRACKER_MAX_CNN];
        int32_t pos = -1;
        const int32_t n = with_z(first, z, true, list, &pos);
        if (n < 0) {
            s->overflow += 1;
            return OVERFLOW;
        }
        const bool ok = replay(s, j + 1, ej->has_estimate != 0, &ej->est, ej->t_us, list, n,
                               pos, cam, cfg);
        if (!ok) {
            if (s->outside_gate + 1 < cfg->reacquire_after) {
                s->outside_gate += 1;
                return OUTSIDE;
            }
            int32_t pos2 = -1;
            const int32_t n2 = with_z(first, z, false, list, &pos2);
            replay(s, j + 1, false, nullptr, ej->t_us, list, n2, -1, cam, cfg);
        }
    }
    s->last_cnn_t_us = z->t_us > s->last_cnn_t_us ? z->t_us : s->last_cnn_t_us;
    s->misses = 0;
    s->outside_gate = 0;
    return ACCEPTED;
}

/* _alive */
bool alive(const sf_gaussians_t *est, const sf_tracker_state_t *s, int64_t t_us,
           const sf_tracker_config_t *cfg) {
    return s->misses < cfg->max_misses && t_us - s->last_cnn_t_us <= cfg->max_coast_us &&
           position_std(est) <= cfg->max_position_std_px;
}

} // namespace

void tracker_init(sf_tracker_state_t *state) {
    state->started = 0;
    state->box_px = 0.0;
    state->last_cnn_t_us = 0;
    state->misses = 0;
    state->outside_gate = 0;
    state->head = 0;
    state->count = 0;
    state->overflow = 0;
}

void tracker_init_at(sf_tracker_state_t *state, int64_t start_us) {
    tracker_init(state);
    state->started = 1;
    state->count = 1;
    sf_history_entry_t *e = entry(state, 0);
    e->t_us = start_us;
    for (int i = 0; i < 3; ++i) {
        e->ego.omega[i] = 0.0;
        e->ego.velocity[i] = 0.0;
    }
    e->ego.has_translation = 0;
    e->ego.depth_m = 0.0;
    e->has_estimate = 0;
    e->n_cnn = 0;
    e->has_event = 0;
    e->event_used = 0;
}

int tracker_step(sf_tracker_state_t *state, int64_t t_us, const sf_ego_t *ego,
                 const sf_camera_t *camera, const sf_tracker_config_t *config,
                 const sf_tracker_cnn_t cnn[TRACKER_MAX_CNN], int32_t n_cnn,
                 const sf_measurement_t *event, sf_track_output_t *out) {
    /* Checks first, so that an error leaves the state as it was. */
    if (n_cnn < 0 || n_cnn > TRACKER_MAX_CNN)
        return TRACKER_ERR_TOO_MANY;
    if (state->started && t_us <= entry(state, state->count - 1)->t_us)
        return TRACKER_ERR_TIME;
    for (int32_t i = 0; i < n_cnn; ++i)
        if (cnn[i].frame_t_us > t_us)
            return TRACKER_ERR_FUTURE_FRAME;
    const int64_t t = t_us;

    /* _advance */
    if (!state->started)
        tracker_init_at(state, t - 1);
    if (state->count == TRACKER_HISTORY) { /* full: the oldest goes */
        state->head = (state->head + 1) % TRACKER_HISTORY;
        state->count -= 1;
        state->overflow += 1;
    }
    {
        const sf_history_entry_t *prev = entry(state, state->count - 1);
        sf_history_entry_t *e = entry(state, state->count);
        e->t_us = t;
        e->ego = *ego;
        e->n_cnn = 0;
        /* events_when "never", or "cnn_missing" without a CNN miss: the event is not offered
         * and stays out of the history (and so of replays) */
        if (config->events_when == 2 || (config->events_when == 1 && state->misses == 0))
            event = nullptr;
        e->has_event = event != nullptr;
        if (event != nullptr) {
            e->event = *event;
            e->event.t_us = t;
        }
        e->event_used = 0;
        e->has_estimate = prev->has_estimate;
        if (prev->has_estimate) {
            predict(&prev->est, (double)(t - prev->t_us) * 1e-6, ego, camera, config, &e->est);
            if (event != nullptr)
                e->event_used = gated_update(&e->est, &e->event, config, true) ? 1 : 0;
        }
        state->count += 1;
    }

    /* apply_cnn_results */
    int32_t accepted = 0, stale = 0;
    for (int32_t i = 0; i < n_cnn; ++i) {
        const sf_tracker_cnn_t *r = &cnn[i];
        if (!r->found) { /* a miss older than the history is stale, as a detection is */
            if (state->count == 0 || r->frame_t_us < entry(state, 0)->t_us)
                stale += 1;
            else
                state->misses += 1;
            continue;
        }
        const double box_px = !r->has_box ? config->default_box_px
                                          : sqrt(py_max(r->x1 - r->x0, 1.0) *
                                                 py_max(r->y1 - r->y0, 1.0));
        sf_measurement_t z;
        z.t_us = r->frame_t_us;
        z.x = r->x;
        z.y = r->y;
        z.sigma_px = cnn_noise_px(box_px, config);
        const Outcome what = apply_detection(state, &z, camera, config);
        if (what == STALE || what == OVERFLOW) {
            stale += 1;
        } else if (what == ACCEPTED) {
            accepted += 1;
            state->box_px = box_px;
        }
    }

    /* the history loses what is older than history_us */
    const int64_t cutoff = t - config->history_us;
    int32_t k = 0;
    while (k < state->count - 1 && entry(state, k + 1)->t_us <= cutoff)
        ++k;
    state->head = (state->head + k) % TRACKER_HISTORY;
    state->count -= k;

    /* life */
    sf_history_entry_t *last = entry(state, state->count - 1);
    if (last->has_estimate && !alive(&last->est, state, t, config)) {
        last->has_estimate = 0;
        state->misses = 0;
        state->outside_gate = 0;
    }
    out->cnn_accepted = accepted;
    out->stale_cnn = stale;
    if (!last->has_estimate) {
        const double nan = __builtin_nan("");
        out->found = 0;
        out->x = out->y = out->vx = out->vy = nan;
        out->position_std_px = nan;
        out->maneuver_probability = 0.0;
        out->event_accepted = 0;
        out->data_t_us = t;
        return TRACKER_OK;
    }
    double x[N];
    mat_t p;
    combine(&last->est, x, p);
    out->found = 1;
    out->x = x[0];
    out->y = x[1];
    out->vx = x[2];
    out->vy = x[3];
    out->position_std_px = position_std(&last->est);
    out->maneuver_probability = last->est.n_models == 2 ? last->est.mu[1] : 0.0;
    out->event_accepted = last->event_used;
    out->data_t_us = last->event_used ? t : state->last_cnn_t_us;
    return TRACKER_OK;
}

int tracker_combined(const sf_tracker_state_t *state, double x[TRACKER_STATE_DIM],
                     double p[TRACKER_STATE_DIM][TRACKER_STATE_DIM]) {
    const sf_gaussians_t *est = tracker_estimate(state);
    if (est == nullptr)
        return 0;
    combine(est, x, p);
    return 1;
}

const sf_gaussians_t *tracker_estimate(const sf_tracker_state_t *state) {
    if (!state->started || state->count < 1)
        return nullptr;
    const sf_history_entry_t *last = entry_c(state, state->count - 1);
    return last->has_estimate ? &last->est : nullptr;
}
