/* _core.c -- one compiled step of every mavhealth LOE filter (issue 13: "<= 20 us a step").
 *
 * Why C: the numpy filters spend ~85-90 % of their ~110-140 us a step in numpy's per-call overhead on
 * 12x12 matrices. numba would remove it too, but `import numba` alone costs more than the 0.4 s import
 * budget of a whole replay and its first-run compile takes seconds; this module imports in well under a
 * millisecond. It is plain C against the CPython API: float64 numpy arrays are read and written in place
 * through the buffer protocol, so the build needs gcc and the Python headers only (no numpy headers).
 *
 * What it computes is exactly the numpy reference (tsukf.py, ukf.py, sigma.py, model.py), operation for
 * operation where that matters for rounding (point drawing, the unscented transform taken as deviations
 * from the central point, central differences, the residual wrap, the LOE box projection); the results
 * agree with the reference to rounding (tests/test_compiled_core.py checks ~1e-10 over whole flights).
 *
 *   Core(kind, meas_name, mixer, mass, g, jxx, jyy, jzz, tx, ty, tz, c, wm0, wmi, wc0, q_diag, q_loe,
 *        dt_ref)
 *       kind 0: two-stage UKF (TwoStageUKF and the ATSUKF variants), 1: augmented UKF (AugmentedUKF).
 *       meas_name "paper6" or "mavlink12"; mixer 4 x n (n <= 8); c, wm0, wmi, wc0 from SigmaPoints;
 *       q_diag the diagonal of Q_x (kind 0, 12 values) or of the augmented Q (kind 1, 12 + n values).
 *   Core.tsukf_step(u, dt, y, mask, x, P_bar, beta, loe, P_loe, delta, R, out, constrain, lo)
 *   Core.aukf_step(u, dt, y, mask, z, P, R, out)
 *       Update the state arrays in place and return (number of outputs used, NIS), or None when the
 *       inputs are refused (wrong type, shape or non-finite values): the caller then runs the reference
 *       input check, which raises the reference error. Nothing is changed when None is returned or
 *       FilterDivergence is raised (except, as in UnscentedKF, the augmented filter's prediction when
 *       the update's factorisation fails).
 *       ``out`` (LAYOUT["size"] float64) receives what the adaptation needs, packed for the outputs
 *       used this step (m' of them): e (m'), nu (m'), Ls (m' x m'), S (m' x m'), Pyy (m' x m'),
 *       H (m' x n), P_loe_prev (n x n); the augmented filter writes e and S only.
 *
 * Matrices are row-major and packed (leading dimension = number of columns). All sums run in index
 * order; the build uses -ffp-contract=off so that no compiler fuses a multiply-add on any target.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

#if defined(__GNUC__) && !defined(__clang__)
/* gcc cannot see that the point loops fill every row they later read */
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif

#define NX 12            /* vehicle state */
#define NMOT 8           /* most motors */
#define NZ (NX + NMOT)   /* largest sigma-point dimension (augmented state) */
#define NPTS (2 * NZ + 1)
#define NY 12            /* most outputs */
#define PI 3.141592653589793 /* math.pi */

#define OFF_E 0
#define OFF_NU (OFF_E + NY)
#define OFF_LS (OFF_NU + NY)
#define OFF_S (OFF_LS + NY * NY)
#define OFF_PYY (OFF_S + NY * NY)
#define OFF_H (OFF_PYY + NY * NY)
#define OFF_PPREV (OFF_H + NY * NMOT)
#define OUT_SIZE (OFF_PPREV + NMOT * NMOT)

enum { KIND_TSUKF = 0, KIND_AUKF = 1 };
enum { MEAS_PAPER6 = 0, MEAS_MAVLINK12 = 1 };

static PyObject *FilterDivergence = NULL; /* mavhealth.errors.FilterDivergence */

typedef struct {
    PyObject_HEAD
    int kind, meas, m, n, nz;
    double mixer[4][NMOT];
    double lin_acc[NMOT];    /* ModelParams._lin_acc: mixer[0] / mass */
    double ang_acc[3][NMOT]; /* ModelParams._ang_acc: mixer[1:4] / inertia */
    double inv_mass, g, k_roll, k_pitch, k_yaw, inv_jxx, inv_jyy, inv_jzz, tx, ty, tz;
    double c, wm0, wmi, wc0; /* sigma points: spread sqrt(n + lambda) and weights */
    double q[NZ], q_loe, dt_ref;
} Core;

/* ---- errors ---------------------------------------------------------------------------------- */

/* FilterDivergence with the text of linalg.chol_lower; `a` is the n x n matrix that failed. */
static int diverged(const double *a, int n, const char *what, int column)
{
    int finite = 1;
    for (int i = 0; i < n * n; i++)
        if (!isfinite(a[i])) { finite = 0; break; }
    PyObject *msg = finite
        ? PyUnicode_FromFormat("%s is not positive definite (Cholesky failed at column %d)", what, column)
        : PyUnicode_FromFormat("%s is not finite", what);
    if (msg == NULL) return -1;
    PyObject *exc = PyObject_CallOneArg(FilterDivergence, msg);
    Py_DECREF(msg);
    if (exc != NULL) {
        PyErr_SetObject(FilterDivergence, exc);
        Py_DECREF(exc);
    }
    return -1;
}

/* ---- small dense linear algebra -------------------------------------------------------------- */

/* Lower Cholesky factor of the lower triangle of a (n x n): a = L L^T, upper triangle of L zero.
 * Fails like LAPACK's potrf, at the first column whose pivot is not > 0 (NaN included).
 * Right-looking (each column updates the trailing triangle), so that the updates of different entries
 * run in parallel; every entry still subtracts L[i][k] L[j][k] in the order k = 0, 1, ... */
static int chol(const double *a, int n, double *L, const char *what)
{
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) L[i * n + j] = j <= i ? a[i * n + j] : 0.0;
    for (int j = 0; j < n; j++) {
        const double d = L[j * n + j];
        if (!(d > 0.0)) return diverged(a, n, what, j + 1);
        const double ljj = sqrt(d);
        L[j * n + j] = ljj;
        for (int i = j + 1; i < n; i++) L[i * n + j] /= ljj;
        for (int i = j + 1; i < n; i++) {
            const double lij = L[i * n + j];
            double *li = L + i * n;
            const double *lj = L + j;
            for (int k = j + 1; k <= i; k++) li[k] -= lij * lj[k * n];
        }
    }
    if (!isfinite(L[n * n - 1])) return diverged(a, n, what, 0);
    return 0;
}

/* B (n x r) <- L^-1 B */
static void fwd(const double *L, int n, double *B, int r)
{
    for (int i = 0; i < n; i++) {
        double *bi = B + i * r;
        for (int k = 0; k < i; k++) {
            const double l = L[i * n + k];
            const double *bk = B + k * r;
            for (int c = 0; c < r; c++) bi[c] -= l * bk[c];
        }
        const double d = L[i * n + i];
        for (int c = 0; c < r; c++) bi[c] /= d;
    }
}

/* B (n x r) <- L^-T B */
static void bwd(const double *L, int n, double *B, int r)
{
    for (int i = n - 1; i >= 0; i--) {
        double *bi = B + i * r;
        for (int k = i + 1; k < n; k++) {
            const double l = L[k * n + i];
            const double *bk = B + k * r;
            for (int c = 0; c < r; c++) bi[c] -= l * bk[c];
        }
        const double d = L[i * n + i];
        for (int c = 0; c < r; c++) bi[c] /= d;
    }
}

/* B (n x r) <- (L L^T)^-1 B, linalg.chol_solve */
static void cho_solve(const double *L, int n, double *B, int r)
{
    fwd(L, n, B, r);
    bwd(L, n, B, r);
}

/* C (m x n) = A (m x k) @ B (k x n) */
static void matmul(const double *A, const double *B, double *C, int m, int k, int n)
{
    for (int i = 0; i < m; i++) {
        double *ci = C + i * n;
        for (int j = 0; j < n; j++) ci[j] = 0.0;
        for (int l = 0; l < k; l++) {
            const double a = A[i * k + l];
            const double *bl = B + l * n;
            for (int j = 0; j < n; j++) ci[j] += a * bl[j];
        }
    }
}

/* C (m x n) = A (m x k) @ B^T, B n x k (through B^T: the sums of different entries run in parallel) */
static void matmul_bt(const double *A, const double *B, double *C, int m, int k, int n)
{
    double Bt[NZ * NZ];
    for (int j = 0; j < n; j++)
        for (int l = 0; l < k; l++) Bt[l * n + j] = B[j * k + l];
    matmul(A, Bt, C, m, k, n);
}

/* T (c x r) = A^T, A r x c */
static void transpose(const double *A, double *T, int r, int c)
{
    for (int i = 0; i < r; i++)
        for (int j = 0; j < c; j++) T[j * r + i] = A[i * c + j];
}

/* A (n x n) <- 0.5 (A + A^T), linalg.symmetrise */
static void symmetrise(double *A, int n)
{
    for (int i = 0; i < n; i++)
        for (int j = 0; j < i; j++) {
            const double v = 0.5 * (A[i * n + j] + A[j * n + i]);
            A[i * n + j] = v;
            A[j * n + i] = v;
        }
}

/* x (n) <- A^-1 b by Gaussian elimination with partial pivoting (np.linalg.solve), A n x n, copied */
static void lu_solve(const double *A_in, const double *b_in, double *x, int n)
{
    double A[NMOT * NMOT], b[NMOT];
    memcpy(A, A_in, sizeof(double) * n * n);
    memcpy(b, b_in, sizeof(double) * n);
    for (int k = 0; k < n; k++) {
        int p = k;
        for (int i = k + 1; i < n; i++)
            if (fabs(A[i * n + k]) > fabs(A[p * n + k])) p = i;
        if (p != k) {
            for (int j = 0; j < n; j++) {
                double t = A[k * n + j]; A[k * n + j] = A[p * n + j]; A[p * n + j] = t;
            }
            double t = b[k]; b[k] = b[p]; b[p] = t;
        }
        for (int i = k + 1; i < n; i++) {
            const double f = A[i * n + k] / A[k * n + k];
            for (int j = k; j < n; j++) A[i * n + j] -= f * A[k * n + j];
            b[i] -= f * b[k];
        }
    }
    for (int i = n - 1; i >= 0; i--) {
        double s = b[i];
        for (int j = i + 1; j < n; j++) s -= A[i * n + j] * x[j];
        x[i] = s / A[i * n + i];
    }
}

/* model.wrap_angle: (a + pi) % (2 pi) - pi with Python's / numpy's floor modulo */
static double wrap(double a)
{
    const double b = 2.0 * PI;
    double mod = fmod(a + PI, b);
    if (mod != 0.0) {
        if ((mod < 0.0) != (b < 0.0)) mod += b;
    } else {
        mod = copysign(0.0, b);
    }
    return mod - PI;
}

/* ---- sigma points and the unscented transform (sigma.py) ------------------------------------- */

/* SigmaPoints.points: row 0 = x, row 1 + i = x + c L[:, i], row 1 + d + i = x - c L[:, i] */
static void draw_points(const double *x, const double *L, int d, double c, double *pts)
{
    const int np = 2 * d + 1;
    memcpy(pts, x, sizeof(double) * d);
    for (int i = 0; i < d; i++) {
        double *plus = pts + (1 + i) * d, *minus = pts + (1 + d + i) * d;
        for (int j = 0; j < d; j++) {
            const double s = c * L[j * d + i];
            plus[j] = s + x[j];
            minus[j] = -s + x[j];
        }
    }
    (void)np;
}

/* SigmaPoints.transform: mean and deviations of np points of dimension d (rows), as offsets from the
 * central point; dev may not alias pts. */
static void transform(const Core *s, const double *pts, int np, int d, double *mean, double *dev)
{
    double off[NZ];
    const double *ref = pts;
    for (int p = 0; p < np; p++)
        for (int j = 0; j < d; j++) dev[p * d + j] = pts[p * d + j] - ref[j];
    for (int j = 0; j < d; j++) off[j] = 0.0;
    for (int p = 0; p < np; p++) {
        const double w = p == 0 ? s->wm0 : s->wmi;
        for (int j = 0; j < d; j++) off[j] += w * dev[p * d + j];
    }
    for (int p = 0; p < np; p++)
        for (int j = 0; j < d; j++) dev[p * d + j] -= off[j];
    for (int j = 0; j < d; j++) mean[j] = ref[j] + off[j];
}

/* unscented_transform's covariance: sum_p (dev_p * wc_p) dev_p^T, lower triangle mirrored */
static void ut_cov(const Core *s, const double *dev, int np, int d, double *C)
{
    for (int i = 0; i < d * d; i++) C[i] = 0.0;
    for (int p = 0; p < np; p++) {
        const double w = p == 0 ? s->wc0 : s->wmi;
        const double *dp = dev + p * d;
        for (int i = 0; i < d; i++) {
            const double a = dp[i] * w;
            double *ci = C + i * d;
            for (int j = 0; j <= i; j++) ci[j] += a * dp[j];
        }
    }
    for (int i = 0; i < d; i++)
        for (int j = 0; j < i; j++) C[j * d + i] = C[i * d + j];
}

/* SigmaPoints.central_diff on deviations of dimension d drawn in `nx` directions:
 * D (d x nx), D[:, i] = (dev[1 + i] - dev[1 + nx + i]) / (2 c) */
static void central_diff(const Core *s, const double *dev, int nx, int d, double *D)
{
    const double two_c = 2.0 * s->c;
    for (int i = 0; i < nx; i++) {
        const double *a = dev + (1 + i) * d, *b = dev + (1 + nx + i) * d;
        for (int k = 0; k < d; k++) D[k * nx + i] = (a[k] - b[k]) / two_c;
    }
}

/* ---- the model (model.py) -------------------------------------------------------------------- */

typedef struct {
    double ang[3];
    double sphi, cphi, sth, cth, spsi, cpsi;
    int valid;
} Trig;

/* sin/cos of a point's Euler angles; the points drawn along the last state directions share the
 * central point's angles (L is lower triangular), so most are computed once */
static void sin_cos(double a, double *s, double *c)
{
#if defined(__GLIBC__)
    sincos(a, s, c); /* glibc: the same results as sin and cos, in one call */
#else
    *s = sin(a);
    *c = cos(a);
#endif
}

static void trig(Trig *t, const double *x)
{
    if (t->valid && memcmp(t->ang, x + 3, sizeof t->ang) == 0) return;
    memcpy(t->ang, x + 3, sizeof t->ang);
    sin_cos(x[3], &t->sphi, &t->cphi);
    sin_cos(x[4], &t->sth, &t->cth);
    sin_cos(x[5], &t->spsi, &t->cpsi);
    t->valid = 1;
}

/* model.forces: [u_z, u_phi, u_theta, u_psi] = mixer @ (u * (1 - loe)) */
static void forces(const Core *s, const double *u, const double *loe, double *fz)
{
    double w[NMOT];
    for (int i = 0; i < s->n; i++) w[i] = u[i] * (1.0 - loe[i]);
    for (int r = 0; r < 4; r++) {
        double acc = 0.0;
        for (int i = 0; i < s->n; i++) acc += s->mixer[r][i] * w[i];
        fz[r] = acc;
    }
}

/* model.f_d(x, u, loe, dt, wrap_yaw=False) for one point (12 values), forces fz given */
static void f_d(const Core *s, const double *x, const double *fz, double dt, Trig *t, double *out)
{
    trig(t, x);
    const double sth_cphi = t->sth * t->cphi;
    const double ax = t->cpsi * sth_cphi + t->spsi * t->sphi;
    const double ay = t->spsi * sth_cphi - t->cpsi * t->sphi;
    const double az = t->cphi * t->cth;
    const double uz_m = fz[0] * s->inv_mass;
    const double dphi = x[9], dth = x[10], dpsi = x[11];
    double f[NX];
    for (int j = 0; j < 6; j++) f[j] = x[6 + j];
    f[6] = -ax * uz_m;
    f[7] = -ay * uz_m;
    f[8] = s->g - az * uz_m;
    f[9] = s->k_roll * (dth * dpsi) + fz[1] * s->inv_jxx + s->tx;
    f[10] = s->k_pitch * (dphi * dpsi) + fz[2] * s->inv_jyy + s->ty;
    f[11] = s->k_yaw * (dphi * dth) + fz[3] * s->inv_jzz + s->tz;
    for (int j = 0; j < NX; j++) out[j] = f[j] * dt + x[j];
}

/* model.loe_jacobian(x, u) for one state: F (12 x n), rows 0-5 zero */
static void loe_jacobian(const Core *s, const double *x, const double *u, double *F)
{
    const int n = s->n;
    double sphi, cphi, sth, cth, spsi, cpsi;
    sin_cos(x[3], &sphi, &cphi);
    sin_cos(x[4], &sth, &cth);
    sin_cos(x[5], &spsi, &cpsi);
    const double a6 = cpsi * sth * cphi + spsi * sphi;
    const double a7 = spsi * sth * cphi - cpsi * sphi;
    const double a8 = cphi * cth;
    memset(F, 0, sizeof(double) * NX * n);
    for (int i = 0; i < n; i++) {
        const double lin = s->lin_acc[i] * u[i];
        F[6 * n + i] = a6 * lin;
        F[7 * n + i] = a7 * lin;
        F[8 * n + i] = a8 * lin;
        for (int r = 0; r < 3; r++) F[(9 + r) * n + i] = -(s->ang_acc[r][i] * u[i]);
    }
}

/* Measurement.h for one state: h_paper (6) or h_mavlink (12, body rates from Euler rates) */
static void h(const Core *s, const double *x, Trig *t, double *y)
{
    if (s->meas == MEAS_PAPER6) {
        memcpy(y, x, sizeof(double) * 6);
        return;
    }
    memcpy(y, x, sizeof(double) * 9);
    trig(t, x);
    const double dphi = x[9], dth = x[10], dpsi = x[11];
    y[9] = dphi - t->sth * dpsi;
    const double cth_dpsi = t->cth * dpsi;
    y[10] = t->cphi * dth + t->sphi * cth_dpsi;
    y[11] = t->cphi * cth_dpsi - t->sphi * dth;
}

/* ---- buffers --------------------------------------------------------------------------------- */

typedef struct {
    Py_buffer v[16];
    int n;
} Bufs;

static void release(Bufs *b)
{
    for (int i = 0; i < b->n; i++) PyBuffer_Release(&b->v[i]);
    b->n = 0;
}

static int is_f64(const Py_buffer *v)
{
    const char *f = v->format;
    if (f == NULL || v->itemsize != 8) return 0;
    if (f[0] == '@' || f[0] == '=') f++;
#if PY_LITTLE_ENDIAN
    else if (f[0] == '<') f++;
#else
    else if (f[0] == '>') f++;
#endif
    return f[0] == 'd' && f[1] == '\0';
}

/* len contiguous float64 values of obj; NULL with an exception set (soft: without) if it has not */
static double *f64(Bufs *b, PyObject *obj, Py_ssize_t len, int writable, const char *name, int soft)
{
    Py_buffer *v = &b->v[b->n];
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, v, flags) < 0) {
        if (soft) { PyErr_Clear(); return NULL; }
        PyErr_Format(PyExc_TypeError, "compiled core: %s must be a %s C-contiguous float64 array",
                     name, writable ? "writable" : "");
        return NULL;
    }
    b->n++;
    if (!is_f64(v) || v->len != len * 8) {
        if (!soft)
            PyErr_Format(PyExc_ValueError, "compiled core: %s must hold %zd float64 values", name, len);
        return NULL;
    }
    return (double *)v->buf;
}

/* The inputs u (n), y (m) and mask (m bools or None): NULL = refused (no exception) */
static int inputs(Bufs *b, const Core *s, PyObject *const *args, const double **u, const double **y,
                  int *idx, int *mm, double *dt)
{
    *dt = PyFloat_AsDouble(args[1]);
    if (*dt == -1.0 && PyErr_Occurred()) { PyErr_Clear(); return 0; }
    if (!(isfinite(*dt) && *dt > 0.0)) return 0;
    if ((*u = f64(b, args[0], s->n, 0, "u", 1)) == NULL) return 0;
    if ((*y = f64(b, args[2], s->m, 0, "y", 1)) == NULL) return 0;
    double sum = 0.0;
    for (int i = 0; i < s->n; i++) sum += (*u)[i];
    if (!isfinite(sum)) return 0;
    *mm = 0;
    if (args[3] == Py_None) {
        for (int i = 0; i < s->m; i++) idx[(*mm)++] = i;
    } else {
        Py_buffer *v = &b->v[b->n];
        if (PyObject_GetBuffer(args[3], v, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) {
            PyErr_Clear();
            return 0;
        }
        b->n++;
        if (v->itemsize != 1 || v->format == NULL || strcmp(v->format, "?") != 0 || v->len != s->m)
            return 0;
        const char *mask = (const char *)v->buf;
        for (int i = 0; i < s->m; i++)
            if (mask[i]) idx[(*mm)++] = i;
        if (*mm == 0) return 0;
    }
    sum = 0.0;
    for (int a = 0; a < *mm; a++) sum += (*y)[idx[a]];
    return isfinite(sum);
}

/* ---- TwoStageUKF.step ------------------------------------------------------------------------ */

/* TwoStageUKF._project_loe: g (n) onto [lo, hi]^n in the metric of P (n x n); x += beta (12 x n) step */
static void project_loe(int n, const double *P, const double *beta, double *g, double *x, double lo,
                        double hi)
{
    int active[NMOT], na = 0;
    double target[NMOT], step[NMOT], sub[NMOT * NMOT], rhs[NMOT], sol[NMOT];
    for (int it = 0; it < n; it++) {
        int added = 0;
        for (int i = 0; i < n; i++) {
            if (!(g[i] < lo || g[i] > hi)) continue;
            int seen = 0;
            for (int a = 0; a < na; a++) seen |= active[a] == i;
            if (!seen) { active[na + added] = i; added++; }
        }
        if (!added) break;
        na += added;
        for (int a = 0; a < na; a++) {
            const double v = g[active[a]];
            target[a] = v < lo ? lo : (v > hi ? hi : v);
        }
        if (na == 1) {
            const int a = active[0];
            const double k = (target[0] - g[a]) / P[a * n + a];
            for (int i = 0; i < n; i++) step[i] = P[i * n + a] * k;
        } else {
            for (int a = 0; a < na; a++) {
                for (int b2 = 0; b2 < na; b2++) sub[a * na + b2] = P[active[a] * n + active[b2]];
                rhs[a] = target[a] - g[active[a]];
            }
            lu_solve(sub, rhs, sol, na);
            for (int i = 0; i < n; i++) {
                double acc = 0.0;
                for (int a = 0; a < na; a++) acc += P[i * n + active[a]] * sol[a];
                step[i] = acc;
            }
        }
        for (int i = 0; i < n; i++) g[i] = g[i] + step[i];
        for (int a = 0; a < na; a++) g[active[a]] = target[a];
        for (int j = 0; j < NX; j++) {
            double acc = 0.0;
            for (int i = 0; i < n; i++) acc += beta[j * n + i] * step[i];
            x[j] = x[j] + acc;
        }
    }
    for (int i = 0; i < n; i++) g[i] = g[i] < lo ? lo : (g[i] > hi ? hi : g[i]);
}

/* What every step method checks first: that the core is of its kind and the argument count. */
static int step_call_ok(const Core *s, int kind, Py_ssize_t nargs, Py_ssize_t want, const char *name)
{
    if (s->kind != kind) {
        PyErr_Format(PyExc_TypeError, "%s on a%s core", name,
                     kind == KIND_TSUKF ? "n augmented-UKF" : " two-stage");
        return 0;
    }
    if (nargs != want) {
        PyErr_Format(PyExc_TypeError, "%s takes %zd arguments", name, want);
        return 0;
    }
    return 1;
}

static PyObject *Core_tsukf_step(Core *s, PyObject *const *args, Py_ssize_t nargs)
{
    if (!step_call_ok(s, KIND_TSUKF, nargs, 14, "tsukf_step")) return NULL;
    Bufs b = {.n = 0};
    PyObject *ret = NULL;
    const int n = s->n, m = s->m, N = NX, NP = 2 * NX + 1;
    const double *u, *y;
    double dt;
    int idx[NY], mm;
    if (!inputs(&b, s, args, &u, &y, idx, &mm, &dt)) {
        release(&b);
        Py_RETURN_NONE;
    }
    double *x, *P_bar, *beta, *loe, *P_loe, *out;
    const double *delta, *R;
    if (!(x = f64(&b, args[4], N, 1, "x", 0)) || !(P_bar = f64(&b, args[5], N * N, 1, "P_bar", 0))
        || !(beta = f64(&b, args[6], N * n, 1, "beta", 0)) || !(loe = f64(&b, args[7], n, 1, "loe", 0))
        || !(P_loe = f64(&b, args[8], n * n, 1, "P_loe", 0))
        || !(delta = f64(&b, args[9], n, 0, "delta", 0)) || !(R = f64(&b, args[10], m * m, 0, "R", 0))
        || !(out = f64(&b, args[11], OUT_SIZE, 1, "out", 0)))
        goto done;
    const int constrain = PyObject_IsTrue(args[12]);
    const double lo = PyFloat_AsDouble(args[13]);
    if (constrain < 0 || (lo == -1.0 && PyErr_Occurred())) goto done;
    const double q_scale = dt / s->dt_ref;

    double Pprev[NMOT * NMOT];
    memcpy(Pprev, P_loe, sizeof(double) * n * n);

    /* ---- prediction: eq. (22)-(24), (37), (39), (32)-(33) */
    double L[NX * NX], pts[NPTS * NX], fpts[NPTS * NX], dev[NPTS * NX], x_pred[NX], cov[NX * NX];
    if (chol(P_bar, N, L, "P\xcc\x84 (bias-free covariance)") < 0) goto done;
    draw_points(x, L, N, s->c, pts);
    double fz[4];
    forces(s, u, loe, fz);
    Trig t = {.valid = 0};
    for (int p = 0; p < NP; p++) f_d(s, pts + p * N, fz, dt, &t, fpts + p * N);
    transform(s, fpts, NP, N, x_pred, dev);
    ut_cov(s, dev, NP, N, cov);
    double D[NX * NX], T[NX * NMOT], r[NX * NMOT], F[NX * NMOT];
    central_diff(s, dev, N, N, D);
    memcpy(T, beta, sizeof(double) * N * n);
    fwd(L, N, T, n);
    matmul(D, T, r, N, N, n); /* F^x beta, eq. (41) */
    loe_jacobian(s, x, u, F);
    for (int i = 0; i < N * n; i++) r[i] = r[i] + dt * F[i]; /* eq. (37) */
    double Pg[NMOT * NMOT], Lg[NMOT * NMOT];
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++)
            Pg[i * n + j] = Pprev[i * n + j] + (i == j ? s->q_loe * (q_scale * delta[j]) : 0.0);
    if (chol(Pg, n, Lg, "P^\xce\xb3 (predicted)") < 0) goto done;
    double rP[NX * NMOT], bt[NMOT * NX], beta_pred[NX * NMOT];
    matmul(r, Pprev, rP, N, n, n);
    transpose(rP, bt, N, n);
    cho_solve(Lg, n, bt, N);
    transpose(bt, beta_pred, n, N); /* eq. (39) */
    double M[NMOT * NMOT], PM[NMOT * NMOT], shrink[NMOT * NMOT];
    memcpy(M, Pprev, sizeof(double) * n * n);
    cho_solve(Lg, n, M, n);
    matmul(Pprev, M, PM, n, n, n);
    for (int i = 0; i < n * n; i++) shrink[i] = Pprev[i] - PM[i];
    double rs[NX * NMOT], rsr[NX * NX], Pb[NX * NX];
    matmul(r, shrink, rs, N, n, n);
    matmul_bt(rs, r, rsr, N, n, N);
    for (int i = 0; i < N; i++)
        for (int j = 0; j < N; j++)
            Pb[i * N + j] = (cov[i * N + j] + (i == j ? q_scale * s->q[i] : 0.0)) + rsr[i * N + j];

    /* ---- update: eq. (25)-(31), (34)-(36), (38), (40) */
    double Lb[NX * NX], ypts[NPTS * NY], y_mean[NY], ydev[NPTS * NY], Pyy[NY * NY];
    if (chol(Pb, N, Lb, "P\xcc\x84 (predicted)") < 0) goto done;
    draw_points(x_pred, Lb, N, s->c, pts);
    t.valid = 0;
    for (int p = 0; p < NP; p++) h(s, pts + p * N, &t, ypts + p * m);
    transform(s, ypts, NP, m, y_mean, ydev);
    ut_cov(s, ydev, NP, m, Pyy);
    for (int i = 0; i < m * m; i++) Pyy[i] += R[i]; /* eq. (27) */
    double Dy[NY * NX], Pxy[NX * NY], T2[NX * NMOT], H[NY * NMOT], e[NY];
    central_diff(s, ydev, N, m, Dy);
    matmul_bt(Lb, Dy, Pxy, N, N, m); /* eq. (28) */
    memcpy(T2, beta_pred, sizeof(double) * N * n);
    fwd(Lb, N, T2, n);
    matmul(Dy, T2, H, m, N, n); /* eq. (38) */
    for (int k = 0; k < m; k++) e[k] = y[k] - y_mean[k];
    for (int k = 3; k < 6; k++) e[k] = wrap(e[k]);
    /* the outputs measured this step: packed copies */
    double em[NY], Pyym[NY * NY], Pxym[NX * NY], Hm[NY * NMOT];
    for (int a = 0; a < mm; a++) {
        em[a] = e[idx[a]];
        for (int c = 0; c < mm; c++) Pyym[a * mm + c] = Pyy[idx[a] * m + idx[c]];
        for (int i = 0; i < n; i++) Hm[a * n + i] = H[idx[a] * n + i];
    }
    for (int j = 0; j < N; j++)
        for (int a = 0; a < mm; a++) Pxym[j * mm + a] = Pxy[j * m + idx[a]];
    double Lyy[NY * NY], kt[NY * NX], Kx[NX * NY];
    if (chol(Pyym, mm, Lyy, "P\xcc\x84^yy") < 0) goto done;
    transpose(Pxym, kt, N, mm);
    cho_solve(Lyy, mm, kt, N);
    transpose(kt, Kx, mm, N); /* eq. (29) */
    double HP[NY * NMOT], HPH[NY * NY], S[NY * NY], Ls[NY * NY];
    matmul(Hm, Pg, HP, mm, n, n);
    matmul_bt(HP, Hm, HPH, mm, n, mm);
    for (int i = 0; i < mm * mm; i++) S[i] = Pyym[i] + HPH[i];
    if (chol(S, mm, Ls, "S = P\xcc\x84^yy + H P^\xce\xb3 H\xe1\xb5\x80") < 0) goto done;
    double Z[NY * NMOT], Kg[NMOT * NY], Kge[NMOT];
    memcpy(Z, HP, sizeof(double) * mm * n);
    cho_solve(Ls, mm, Z, n);
    transpose(Z, Kg, mm, n); /* eq. (34) */
    for (int i = 0; i < n; i++) {
        double acc = 0.0;
        for (int a = 0; a < mm; a++) acc += Kg[i * mm + a] * em[a];
        Kge[i] = acc;
    }

    /* ---- every factorisation succeeded: write the state */
    double KgHP[NMOT * NMOT], KxH[NX * NMOT], KxPxy[NX * NX];
    for (int i = 0; i < n; i++) loe[i] = loe[i] + Kge[i]; /* eq. (35) */
    matmul(Kg, HP, KgHP, n, mm, n);
    for (int i = 0; i < n * n; i++) P_loe[i] = Pg[i] - KgHP[i]; /* eq. (36) */
    symmetrise(P_loe, n);
    matmul(Kx, Hm, KxH, N, mm, n);
    for (int i = 0; i < N * n; i++) beta[i] = beta_pred[i] - KxH[i]; /* eq. (40) */
    matmul_bt(Kx, Pxym, KxPxy, N, mm, N);
    for (int i = 0; i < N * N; i++) P_bar[i] = Pb[i] - KxPxy[i]; /* eq. (31) */
    symmetrise(P_bar, N);
    for (int j = 0; j < N; j++) { /* eq. (20) with (30), (35) */
        double a = 0.0, c = 0.0;
        for (int k = 0; k < mm; k++) a += Kx[j * mm + k] * em[k];
        for (int i = 0; i < n; i++) c += beta[j * n + i] * Kge[i];
        x[j] = (x_pred[j] + a) + c;
    }
    for (int j = 3; j < 6; j++) x[j] = wrap(x[j]);
    if (constrain) {
        int outside = 0;
        for (int i = 0; i < n; i++) outside |= loe[i] < lo || loe[i] > 1.0;
        if (outside) project_loe(n, P_loe, beta, loe, x, lo, 1.0);
    }
    double nu[NY], nis = 0.0;
    memcpy(nu, em, sizeof(double) * mm);
    fwd(Ls, mm, nu, 1);
    for (int a = 0; a < mm; a++) nis += nu[a] * nu[a];
    memcpy(out + OFF_E, em, sizeof(double) * mm);
    memcpy(out + OFF_NU, nu, sizeof(double) * mm);
    memcpy(out + OFF_LS, Ls, sizeof(double) * mm * mm);
    memcpy(out + OFF_S, S, sizeof(double) * mm * mm);
    memcpy(out + OFF_PYY, Pyym, sizeof(double) * mm * mm);
    memcpy(out + OFF_H, Hm, sizeof(double) * mm * n);
    memcpy(out + OFF_PPREV, Pprev, sizeof(double) * n * n);
    ret = Py_BuildValue("(id)", mm, nis);
done:
    release(&b);
    return ret;
}

/* ---- AugmentedUKF.step: UnscentedKF.predict then UnscentedKF.update on [x; loe] ---------------- */

static PyObject *Core_aukf_step(Core *s, PyObject *const *args, Py_ssize_t nargs)
{
    if (!step_call_ok(s, KIND_AUKF, nargs, 8, "aukf_step")) return NULL;
    Bufs b = {.n = 0};
    PyObject *ret = NULL;
    const int n = s->n, m = s->m, d = s->nz, NP = 2 * s->nz + 1;
    const double *u, *y;
    double dt;
    int idx[NY], mm;
    if (!inputs(&b, s, args, &u, &y, idx, &mm, &dt)) {
        release(&b);
        Py_RETURN_NONE;
    }
    double *z, *P, *out;
    const double *R;
    if (!(z = f64(&b, args[4], d, 1, "x", 0)) || !(P = f64(&b, args[5], d * d, 1, "P", 0))
        || !(R = f64(&b, args[6], m * m, 0, "R", 0)) || !(out = f64(&b, args[7], OUT_SIZE, 1, "out", 0)))
        goto done;
    const double q_scale = dt / s->dt_ref;

    /* predict */
    double L[NZ * NZ], pts[NPTS * NZ], fpts[NPTS * NZ], dev[NPTS * NZ], zp[NZ], cov[NZ * NZ];
    if (chol(P, d, L, "P (before prediction)") < 0) goto done;
    draw_points(z, L, d, s->c, pts);
    Trig t = {.valid = 0};
    for (int p = 0; p < NP; p++) {
        const double *src = pts + p * d;
        double *dst = fpts + p * d, fz[4];
        forces(s, u, src + NX, fz);
        f_d(s, src, fz, dt, &t, dst);
        memcpy(dst + NX, src + NX, sizeof(double) * n);
    }
    transform(s, fpts, NP, d, zp, dev);
    ut_cov(s, dev, NP, d, cov);
    for (int i = 0; i < d; i++) cov[i * d + i] += q_scale * s->q[i];
    symmetrise(cov, d);
    memcpy(z, zp, sizeof(double) * d); /* UnscentedKF.predict has stored them when update fails */
    memcpy(P, cov, sizeof(double) * d * d);

    /* update */
    double ypts[NPTS * NY], y_mean[NY], ydev[NPTS * NY], Pyy[NY * NY], e[NY];
    if (chol(cov, d, L, "P (predicted)") < 0) goto done;
    draw_points(zp, L, d, s->c, pts);
    t.valid = 0;
    for (int p = 0; p < NP; p++) h(s, pts + p * d, &t, ypts + p * m);
    transform(s, ypts, NP, m, y_mean, ydev);
    ut_cov(s, ydev, NP, m, Pyy);
    for (int i = 0; i < m * m; i++) Pyy[i] += R[i]; /* S */
    for (int k = 0; k < m; k++) e[k] = y[k] - y_mean[k];
    for (int k = 3; k < 6; k++) e[k] = wrap(e[k]);
    double em[NY], Sm[NY * NY], Pxy[NZ * NY], Ls[NY * NY];
    for (int a = 0; a < mm; a++) {
        em[a] = e[idx[a]];
        for (int c = 0; c < mm; c++) Sm[a * mm + c] = Pyy[idx[a] * m + idx[c]];
    }
    for (int i = 0; i < d * mm; i++) Pxy[i] = 0.0;
    for (int p = 0; p < NP; p++) {
        const double w = p == 0 ? s->wc0 : s->wmi;
        const double *yp = ydev + p * m;
        for (int i = 0; i < d; i++) {
            const double a = (pts[p * d + i] - zp[i]) * w;
            for (int c = 0; c < mm; c++) Pxy[i * mm + c] += a * yp[idx[c]];
        }
    }
    if (chol(Sm, mm, Ls, "innovation covariance S") < 0) goto done;
    double kt[NY * NZ], K[NZ * NY], KS[NZ * NY], KSK[NZ * NZ], w[NY];
    transpose(Pxy, kt, d, mm);
    cho_solve(Ls, mm, kt, d);
    transpose(kt, K, mm, d);
    for (int i = 0; i < d; i++) {
        double acc = 0.0;
        for (int a = 0; a < mm; a++) acc += K[i * mm + a] * em[a];
        z[i] = zp[i] + acc;
    }
    for (int j = 3; j < 6; j++) z[j] = wrap(z[j]);
    matmul(K, Sm, KS, d, mm, mm);
    matmul_bt(KS, K, KSK, d, mm, d);
    for (int i = 0; i < d * d; i++) P[i] = cov[i] - KSK[i];
    symmetrise(P, d);
    memcpy(w, em, sizeof(double) * mm);
    cho_solve(Ls, mm, w, 1);
    double nis = 0.0;
    for (int a = 0; a < mm; a++) nis += em[a] * w[a];
    memcpy(out + OFF_E, em, sizeof(double) * mm);
    memcpy(out + OFF_S, Sm, sizeof(double) * mm * mm);
    ret = Py_BuildValue("(id)", mm, nis);
done:
    release(&b);
    return ret;
}

/* ---- the type -------------------------------------------------------------------------------- */

static int Core_init(Core *s, PyObject *args, PyObject *kwds)
{
    int kind;
    const char *meas;
    PyObject *mixer_obj, *q_obj;
    double mass, g, jxx, jyy, jzz;
    if (kwds != NULL && PyDict_GET_SIZE(kwds)) {
        PyErr_SetString(PyExc_TypeError, "Core takes positional arguments only");
        return -1;
    }
    if (!PyArg_ParseTuple(args, "isOddddddddddddOdd", &kind, &meas, &mixer_obj, &mass, &g, &jxx, &jyy,
                          &jzz, &s->tx, &s->ty, &s->tz, &s->c, &s->wm0, &s->wmi, &s->wc0, &q_obj,
                          &s->q_loe, &s->dt_ref))
        return -1;
    if (kind != KIND_TSUKF && kind != KIND_AUKF) {
        PyErr_SetString(PyExc_ValueError, "kind: 0 (two-stage) or 1 (augmented)");
        return -1;
    }
    if (strcmp(meas, "paper6") == 0) {
        s->meas = MEAS_PAPER6;
        s->m = 6;
    } else if (strcmp(meas, "mavlink12") == 0) {
        s->meas = MEAS_MAVLINK12;
        s->m = 12;
    } else {
        PyErr_Format(PyExc_ValueError, "no compiled measurement model %s", meas);
        return -1;
    }
    Py_buffer v;
    if (PyObject_GetBuffer(mixer_obj, &v, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) return -1;
    const Py_ssize_t count = is_f64(&v) ? v.len / 8 : 0;
    if (count % 4 != 0 || count / 4 < 1 || count / 4 > NMOT) {
        PyBuffer_Release(&v);
        PyErr_Format(PyExc_ValueError, "mixer: 4 x n float64 values, 1 <= n <= %d", NMOT);
        return -1;
    }
    s->kind = kind;
    s->n = (int)(count / 4);
    s->nz = kind == KIND_AUKF ? NX + s->n : NX;
    const double *mx = (const double *)v.buf;
    for (int r = 0; r < 4; r++)
        for (int i = 0; i < s->n; i++) s->mixer[r][i] = mx[r * s->n + i];
    PyBuffer_Release(&v);
    if (PyObject_GetBuffer(q_obj, &v, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) return -1;
    if (!is_f64(&v) || v.len != 8 * s->nz) {
        PyBuffer_Release(&v);
        PyErr_Format(PyExc_ValueError, "q_diag: %d float64 values", s->nz);
        return -1;
    }
    memcpy(s->q, v.buf, sizeof(double) * s->nz);
    PyBuffer_Release(&v);
    const double J[3] = {jxx, jyy, jzz};
    for (int i = 0; i < s->n; i++) {
        s->lin_acc[i] = s->mixer[0][i] / mass;
        for (int r = 0; r < 3; r++) s->ang_acc[r][i] = s->mixer[1 + r][i] / J[r];
    }
    s->inv_mass = 1.0 / mass;
    s->g = g;
    s->k_roll = (jyy - jzz) / jxx;
    s->k_pitch = (jzz - jxx) / jyy;
    s->k_yaw = (jxx - jyy) / jzz;
    s->inv_jxx = 1.0 / jxx;
    s->inv_jyy = 1.0 / jyy;
    s->inv_jzz = 1.0 / jzz;
    return 0;
}

static PyObject *Core_get_n(Core *s, void *closure)
{
    (void)closure;
    return PyLong_FromLong(s->n);
}

static PyMethodDef Core_methods[] = {
    {"tsukf_step", (PyCFunction)(void (*)(void))Core_tsukf_step, METH_FASTCALL,
     "tsukf_step(u, dt, y, mask, x, P_bar, beta, loe, P_loe, delta, R, out, constrain, lo)"
     " -> (outputs used, NIS) or None (inputs refused)"},
    {"aukf_step", (PyCFunction)(void (*)(void))Core_aukf_step, METH_FASTCALL,
     "aukf_step(u, dt, y, mask, z, P, R, out) -> (outputs used, NIS) or None (inputs refused)"},
    {NULL, NULL, 0, NULL},
};

static PyGetSetDef Core_getset[] = {
    {"n_motors", (getter)Core_get_n, NULL, "number of motors", NULL},
    {NULL, NULL, NULL, NULL, NULL},
};

static PyTypeObject CoreType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "mavhealth.filters._core.Core",
    .tp_basicsize = sizeof(Core),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Model, noise and sigma-point constants of one filter, and its compiled step.",
    .tp_methods = Core_methods,
    .tp_getset = Core_getset,
    .tp_init = (initproc)Core_init,
    .tp_new = PyType_GenericNew,
};

static struct PyModuleDef core_module = {
    PyModuleDef_HEAD_INIT, "_core",
    "The compiled step of the mavhealth LOE filters (see _core.c; selected by mavhealth.filters.compiled).",
    -1, NULL, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__core(void)
{
    PyObject *errors = PyImport_ImportModule("mavhealth.errors");
    if (errors == NULL) return NULL;
    FilterDivergence = PyObject_GetAttrString(errors, "FilterDivergence");
    Py_DECREF(errors);
    if (FilterDivergence == NULL) return NULL;
    if (PyType_Ready(&CoreType) < 0) return NULL;
    PyObject *mod = PyModule_Create(&core_module);
    if (mod == NULL) return NULL;
    Py_INCREF(&CoreType);
    if (PyModule_AddObject(mod, "Core", (PyObject *)&CoreType) < 0) {
        Py_DECREF(&CoreType);
        Py_DECREF(mod);
        return NULL;
    }
    PyObject *layout = Py_BuildValue("{sisisisisisisisi}", "e", OFF_E, "nu", OFF_NU, "Ls", OFF_LS, "S", OFF_S,
                                     "Pyy", OFF_PYY, "H", OFF_H, "P_loe_prev", OFF_PPREV, "size", OUT_SIZE);
    if (layout == NULL || PyModule_AddObject(mod, "LAYOUT", layout) < 0) {
        Py_XDECREF(layout);
        Py_DECREF(mod);
        return NULL;
    }
    if (PyModule_AddIntConstant(mod, "MAX_MOTORS", NMOT) < 0) {
        Py_DECREF(mod);
        return NULL;
    }
    return mod;
}
