"""C source of the native CPU kernels (``ocra_torch.native`` compiles and loads it).

The maths is ``ocra_torch.scalar_loss`` line for line (module docstrings of kinematics,
loss_grad and scalar_loss): the aligned chain product, the loss terms in the same order, the
analytic gradient through the geometric Jacobian; and the multi-start L-BFGS of
``ocra_torch.solvers.lbfgs_step`` for one problem at a time, with the restarts of
``lbfgs_multistart`` decided per frame, each iteration's trial points of a frame's K starts
evaluated together by the vectorised kernel (``eval_z_batch``). The robot is data (arrays filled by ``ocra_init``), so
one compiled library serves every robot and loss. Kept as a Python string so that it ships
inside the package with the Python modules; ``ocra_eval`` evaluates blocks of configurations
with the vectorised kernel of ``native_lanes_src``.
"""

from .native_lanes_src import C_HEADER, C_LANES
from .native_pool_src import C_POOL

C_BASE_1 = r"""
#include <math.h>
#include <stdlib.h>
#include <string.h>

"""

C_BASE_2 = r"""
#define MAXF 64
#define MAXM 16
#define MAXD 16
#define FIXED 0
#define REVOLUTE 1
#define PRISMATIC 2
#define TWO_OVER_PI 0.63661977236758134308  /* 2 / pi, as Python's 2.0 / math.pi */

typedef struct {
    int nf, nth, dof, m, identity, has_cee, reference;
    int kind[MAXF], ti[MAXF], chain[MAXM], bounded[MAXD];
    int njoint, jframe[MAXD], jkind[MAXD];
    int below[MAXD][MAXM];
    double alpha, beta, gamma, k, p;
    double G[MAXF][9], pt[MAXF][3], CeeT[9];
    double A[MAXD][MAXD], b[MAXD], c[MAXD], r[MAXD];
} Robot;

int ocra_robot_size(void) { return (int)sizeof(Robot); }

/* ip: nf, nth, dof, m, identity, has_cee, reference, kind[nf], ti[nf], chain[m], bounded[dof]
   dp: alpha, beta, gamma, k, p, G[nf*9], pt[nf*3], CeeT[9], A[nth*dof], b[nth], c[dof], r[dof] */
int ocra_init(Robot* R, const int* ip, const double* dp) {
    int i, j, o = 0;
    memset(R, 0, sizeof(Robot));
    R->nf = ip[o++]; R->nth = ip[o++]; R->dof = ip[o++]; R->m = ip[o++];
    R->identity = ip[o++]; R->has_cee = ip[o++]; R->reference = ip[o++];
    if (R->nf > MAXF || R->nth > MAXD || R->dof > MAXD || R->m > MAXM || R->m < 2) return -1;
    for (i = 0; i < R->nf; i++) R->kind[i] = ip[o++];
    for (i = 0; i < R->nf; i++) R->ti[i] = ip[o++];
    for (i = 0; i < R->m; i++) R->chain[i] = ip[o++];
    for (i = 0; i < R->dof; i++) R->bounded[i] = ip[o++];
    o = 0;
    R->alpha = dp[o++]; R->beta = dp[o++]; R->gamma = dp[o++]; R->k = dp[o++]; R->p = dp[o++];
    for (i = 0; i < R->nf; i++) for (j = 0; j < 9; j++) R->G[i][j] = dp[o++];
    for (i = 0; i < R->nf; i++) for (j = 0; j < 3; j++) R->pt[i][j] = dp[o++];
    for (j = 0; j < 9; j++) R->CeeT[j] = dp[o++];
    for (i = 0; i < R->nth; i++) for (j = 0; j < R->dof; j++) R->A[i][j] = dp[o++];
    for (i = 0; i < R->nth; i++) R->b[i] = dp[o++];
    for (i = 0; i < R->dof; i++) R->c[i] = dp[o++];
    for (i = 0; i < R->dof; i++) R->r[i] = dp[o++];
    R->njoint = 0;
    for (i = 1; i < R->nf; i++) if (R->kind[i] != FIXED) {
        R->jframe[R->njoint] = i; R->jkind[R->njoint] = R->kind[i]; R->njoint++;
    }
    if (R->njoint != R->nth) return -2;
    for (i = 0; i < R->njoint; i++) for (j = 0; j < R->m; j++) R->below[i][j] = R->chain[j] >= R->jframe[i];
    return 0;
}

/* distance from p to the segment a + t u (t clipped; |u|^2 <= 1e-6 measures from a) */
static inline double seg(const double* p, const double* a, const double* u, double uu, double* t_out, double* nh) {
    double ap0 = p[0] - a[0], ap1 = p[1] - a[1], ap2 = p[2] - a[2], t, v0, v1, v2, d2, d;
    if (uu <= 1e-6) t = 0.0;
    else {
        t = (ap0 * u[0] + ap1 * u[1] + ap2 * u[2]) / uu;
        t = t < 0.0 ? 0.0 : (t > 1.0 ? 1.0 : t);
    }
    v0 = ap0 - t * u[0]; v1 = ap1 - t * u[1]; v2 = ap2 - t * u[2];
    d2 = v0 * v0 + v1 * v1 + v2 * v2;
    *t_out = t;
    if (d2 == 0.0) { nh[0] = nh[1] = nh[2] = 0.0; return 0.0; }
    d = sqrt(d2);
    nh[0] = v0 / d; nh[1] = v1 / d; nh[2] = v2 / d;
    return d;
}

static inline double ipow(double x, double p) {
    if (p == 6.0) { double x2 = x * x; return x2 * x2 * x2; }
    if (p == 7.0) { double x2 = x * x; return x2 * x2 * x2 * x; }
    return pow(x, p);
}

/* soft minimum over n distances and its weights dcd/dd */
static double softmin(const Robot* R, const double* d, int n, double* w) {
    int i;
    double lo = d[0];
    for (i = 1; i < n; i++) if (d[i] < lo) lo = d[i];
    if (R->reference) {
        double s = 0.0;
        for (i = 0; i < n; i++) { w[i] = exp(-R->k * (d[i] - lo)); s += w[i]; }
        for (i = 0; i < n; i++) w[i] /= s;
        return -(log(s) - R->k * lo) / R->k;
    } else {
        double rr[2 * MAXM], s = 0.0, scale;
        for (i = 0; i < n; i++) { rr[i] = d[i] == 0.0 ? 1.0 : lo / d[i]; s += ipow(rr[i], R->p); }
        scale = pow(s, -1.0 / R->p);
        for (i = 0; i < n; i++) w[i] = d[i] == 0.0 ? 0.0 : ipow(rr[i] * scale, R->p + 1.0);
        return lo * scale;
    }
}

static void quat_wxyz(const double* M, double* q) {
    double m00 = M[0], m01 = M[1], m02 = M[2], m10 = M[3], m11 = M[4], m12 = M[5], m20 = M[6], m21 = M[7], m22 = M[8];
    double sq[4] = {1.0 + m00 + m11 + m22, 1.0 + m00 - m11 - m22, 1.0 - m00 + m11 - m22, 1.0 - m00 - m11 + m22};
    int k = 0, i;
    double r, d;
    for (i = 1; i < 4; i++) if (sq[i] > sq[k]) k = i;
    r = sqrt(sq[k] > 0.1 ? sq[k] : 0.1);
    d = 2 * r;
    if (k == 0) { q[0] = r * r / d; q[1] = (m21 - m12) / d; q[2] = (m02 - m20) / d; q[3] = (m10 - m01) / d; }
    else if (k == 1) { q[0] = (m21 - m12) / d; q[1] = r * r / d; q[2] = (m10 + m01) / d; q[3] = (m02 + m20) / d; }
    else if (k == 2) { q[0] = (m02 - m20) / d; q[1] = (m10 + m01) / d; q[2] = r * r / d; q[3] = (m12 + m21) / d; }
    else { q[0] = (m10 - m01) / d; q[1] = (m20 + m02) / d; q[2] = (m21 + m12) / d; q[3] = r * r / d; }
}

/* L and dL/dq at q (dof) against tgt (13): shoulder, elbow, hand, quaternion xyzw */
static double eval_one(const Robot* R, const double* q, const double* tgt, double* grad, double* terms) {
    int i, j, c, k, kf;
    const int m = R->m, dof = R->dof;
    double th[MAXD], Rm[9], p[3], pos[MAXF][3], wj[MAXD][3], oj[MAXD][3];
    double P[MAXM][3], segA[MAXM][3], segU[MAXM][3], segUU[MAXM], segUh[MAXM][3];
    double lenH, lenR, length, cds[MAXM + 2], coef[MAXM + 2];
    double g[MAXM][3], drho[3];
    int nj = 0;
    for (i = 0; i < dof; i++) if (!isfinite(q[i])) goto bad;
    for (i = 0; i < 13; i++) if (!isfinite(tgt[i])) goto bad;
    for (i = 0; i < R->nth; i++) {
        if (R->identity) { th[i] = q[i]; continue; }
        double s = 0.0;
        for (j = 0; j < dof; j++) if (R->A[i][j] != 0.0) s += R->A[i][j] * q[j];
        th[i] = s + R->b[i];
    }
    /* FK: aligned chain product */
    Rm[0] = Rm[4] = Rm[8] = 1.0; Rm[1] = Rm[2] = Rm[3] = Rm[5] = Rm[6] = Rm[7] = 0.0;
    p[0] = p[1] = p[2] = 0.0;
    pos[0][0] = pos[0][1] = pos[0][2] = 0.0;
    for (kf = 1; kf < R->nf; kf++) {
        const double* G = R->G[kf];
        const double* t = R->pt[kf];
        double M[9], np0, np1, np2;
        np0 = p[0] + Rm[0] * t[0] + Rm[1] * t[1] + Rm[2] * t[2];
        np1 = p[1] + Rm[3] * t[0] + Rm[4] * t[1] + Rm[5] * t[2];
        np2 = p[2] + Rm[6] * t[0] + Rm[7] * t[1] + Rm[8] * t[2];
        p[0] = np0; p[1] = np1; p[2] = np2;
        for (i = 0; i < 3; i++) for (j = 0; j < 3; j++)
            M[3 * i + j] = Rm[3 * i] * G[j] + Rm[3 * i + 1] * G[3 + j] + Rm[3 * i + 2] * G[6 + j];
        if (R->kind[kf] == REVOLUTE) {
            double cs = cos(th[R->ti[kf]]), sn = sin(th[R->ti[kf]]), a0, a1;
            for (i = 0; i < 3; i++) {
                a0 = M[3 * i]; a1 = M[3 * i + 1];
                M[3 * i] = a0 * cs + a1 * sn;
                M[3 * i + 1] = a1 * cs - a0 * sn;
            }
        } else if (R->kind[kf] == PRISMATIC) {
            double v = th[R->ti[kf]];
            p[0] += v * M[2]; p[1] += v * M[5]; p[2] += v * M[8];
        }
        if (R->kind[kf] != FIXED) {
            wj[nj][0] = M[2]; wj[nj][1] = M[5]; wj[nj][2] = M[8];
            oj[nj][0] = p[0]; oj[nj][1] = p[1]; oj[nj][2] = p[2];
            nj++;
        }
        memcpy(Rm, M, sizeof(M));
        pos[kf][0] = p[0]; pos[kf][1] = p[1]; pos[kf][2] = p[2];
    }
    if (R->has_cee) {
        double M[9];
        const double* C = R->CeeT;
        for (i = 0; i < 3; i++) for (j = 0; j < 3; j++)
            M[3 * i + j] = Rm[3 * i] * C[j] + Rm[3 * i + 1] * C[3 + j] + Rm[3 * i + 2] * C[6 + j];
        memcpy(Rm, M, sizeof(M));
    }
    for (j = 0; j < m; j++) for (c = 0; c < 3; c++) P[j][c] = pos[R->chain[j]][c];
    const double *s = tgt, *e = tgt + 3, *h = tgt + 6;
    const double tqx = tgt[9], tqy = tgt[10], tqz = tgt[11], tqw = tgt[12];
    /* lengths */
    {
        double u0 = e[0] - s[0], u1 = e[1] - s[1], u2 = e[2] - s[2];
        double v0 = h[0] - e[0], v1 = h[1] - e[1], v2 = h[2] - e[2];
        lenH = sqrt(u0 * u0 + u1 * u1 + u2 * u2) + sqrt(v0 * v0 + v1 * v1 + v2 * v2);
    }
    lenR = 0.0;
    for (i = 0; i < m - 1; i++) {
        double nu;
        for (c = 0; c < 3; c++) { segA[i][c] = P[i][c]; segU[i][c] = P[i + 1][c] - P[i][c]; }
        segUU[i] = segU[i][0] * segU[i][0] + segU[i][1] * segU[i][1] + segU[i][2] * segU[i][2];
        nu = sqrt(segUU[i]);
        lenR += nu;
        for (c = 0; c < 3; c++) segUh[i][c] = nu > 0 ? segU[i][c] / nu : 0.0;
    }
    length = lenH + lenR + 1e-8;
    for (j = 0; j < m; j++) g[j][0] = g[j][1] = g[j][2] = 0.0;
    /* chain distances: elbow, hand -> robot segments; robot points -> human segments */
    double dd[MAXM], tt[MAXM], nn[MAXM][3], ww[MAXM];
    double gcd[MAXM + 2][MAXM][3];   /* d cd_j / d R_k, sparse in practice */
    int ncd = 0, pi;
    memset(gcd, 0, sizeof(double) * (m + 2) * MAXM * 3);
    for (pi = 0; pi < 2; pi++) {
        const double* pt_ = pi == 0 ? e : h;
        for (i = 0; i < m - 1; i++) dd[i] = seg(pt_, segA[i], segU[i], segUU[i], &tt[i], nn[i]);
        cds[ncd] = softmin(R, dd, m - 1, ww);
        /* gathered per point (point k: start of segment k, end of segment k-1) */
        for (k = 0; k < m; k++) for (c = 0; c < 3; c++) {
            double acc = 0.0;
            if (k < m - 1 && ww[k] != 0.0 && dd[k] != 0.0) acc += -ww[k] * (1.0 - tt[k]) * nn[k][c];
            if (k > 0 && ww[k - 1] != 0.0 && dd[k - 1] != 0.0) acc += -ww[k - 1] * tt[k - 1] * nn[k - 1][c];
            gcd[ncd][k][c] = acc;
        }
        ncd++;
    }
    {
        double hA[2][3], hU[2][3], hUU[2];
        for (c = 0; c < 3; c++) { hA[0][c] = s[c]; hU[0][c] = e[c] - s[c]; hA[1][c] = e[c]; hU[1][c] = h[c] - e[c]; }
        for (i = 0; i < 2; i++) hUU[i] = hU[i][0] * hU[i][0] + hU[i][1] * hU[i][1] + hU[i][2] * hU[i][2];
        for (j = 0; j < m; j++) {
            for (i = 0; i < 2; i++) dd[i] = seg(P[j], hA[i], hU[i], hUU[i], &tt[i], nn[i]);
            cds[ncd] = softmin(R, dd, 2, ww);
            for (i = 0; i < 2; i++) {
                if (ww[i] == 0.0 || dd[i] == 0.0) continue;
                for (c = 0; c < 3; c++) gcd[ncd][j][c] += ww[i] * nn[i][c];
            }
            ncd++;
        }
    }
    double eps_s;
    if (R->reference) {
        double sum = 0.0;
        for (i = 0; i < ncd; i++) sum += cds[i];
        eps_s = sum / length;
        for (i = 0; i < ncd; i++) coef[i] = 1.0 / length;
    } else {
        double n2 = 0.0, nrm;
        for (i = 0; i < ncd; i++) n2 += cds[i] * cds[i];
        nrm = sqrt(n2);
        eps_s = nrm * sqrt((double)ncd) / length;
        for (i = 0; i < ncd; i++) coef[i] = nrm != 0.0 ? sqrt((double)ncd) * cds[i] / nrm / length : 0.0;
    }
    /* EE position and orientation */
    double ee0 = P[m - 1][0] - h[0], ee1 = P[m - 1][1] - h[1], ee2 = P[m - 1][2] - h[2];
    double dee2 = ee0 * ee0 + ee1 * ee1 + ee2 * ee2, dee = sqrt(dee2);
    double eps_ee = dee / length;
    double qr[4];
    quat_wxyz(Rm, qr);
    double bw = tqw, bx = -tqx, by = -tqy, bz = -tqz;
    double w = qr[0] * bw - qr[1] * bx - qr[2] * by - qr[3] * bz;
    double vx = qr[0] * bx + qr[1] * bw + qr[2] * bz - qr[3] * by;
    double vy = qr[0] * by - qr[1] * bz + qr[2] * bw + qr[3] * bx;
    double vz = qr[0] * bz + qr[1] * by - qr[2] * bx + qr[3] * bw;
    double v2 = vx * vx + vy * vy + vz * vz, y;
    int live;
    if (R->reference) { y = sqrt(v2 > 1e-12 ? v2 : 1e-12); live = v2 >= 1e-12; }
    else { y = sqrt(v2); live = v2 != 0.0; }
    double x = fabs(w);
    double eps_o = TWO_OVER_PI * atan2(y, x);
    double total = R->alpha * eps_s * eps_s + R->beta * eps_o * eps_o + R->gamma * eps_ee * eps_ee;
    if (terms) { terms[0] = eps_s; terms[1] = eps_o; terms[2] = eps_ee; }
    /* dL/dR_j and rho */
    double a_s = 2 * R->alpha * eps_s, a_o = 2 * R->beta * eps_o, a_ee = 2 * R->gamma * eps_ee;
    for (i = 0; i < ncd; i++) {
        double kk = a_s * coef[i];
        if (kk == 0.0) continue;
        for (j = 0; j < m; j++) for (c = 0; c < 3; c++) g[j][c] += kk * gcd[i][j][c];
    }
    double dl = -(a_s * eps_s + a_ee * eps_ee) / length;
    if (dl != 0.0) for (k = 0; k < m; k++) for (c = 0; c < 3; c++) {
        double acc = 0.0;
        if (k > 0) acc += segUh[k - 1][c];
        if (k < m - 1) acc -= segUh[k][c];
        g[k][c] += dl * acc;
    }
    if (dee2 != 0.0 && a_ee != 0.0) {
        double kk = a_ee / length / dee;
        g[m - 1][0] += kk * ee0; g[m - 1][1] += kk * ee1; g[m - 1][2] += kk * ee2;
    }
    {
        double cy = live ? w / (2 * y) : 0.0;
        double sgn = w > 0 ? 1.0 : (w < 0 ? -1.0 : 0.0);
        double ko = a_o * TWO_OVER_PI * (x * cy + 0.5 * y * sgn) / (x * x + y * y);
        drho[0] = ko * vx; drho[1] = ko * vy; drho[2] = ko * vz;
    }
    /* chain rule through the FK */
    double dth[MAXD];
    for (i = 0; i < R->njoint; i++) {
        double F[3] = {0, 0, 0}, Mo[3] = {0, 0, 0};
        for (j = 0; j < m; j++) {
            if (!R->below[i][j]) continue;
            F[0] += g[j][0]; F[1] += g[j][1]; F[2] += g[j][2];
            Mo[0] += P[j][1] * g[j][2] - P[j][2] * g[j][1];
            Mo[1] += P[j][2] * g[j][0] - P[j][0] * g[j][2];
            Mo[2] += P[j][0] * g[j][1] - P[j][1] * g[j][0];
        }
        if (R->jkind[i] == REVOLUTE) {
            const double* o = oj[i];
            double t0 = Mo[0] - (o[1] * F[2] - o[2] * F[1]) + drho[0];
            double t1 = Mo[1] - (o[2] * F[0] - o[0] * F[2]) + drho[1];
            double t2 = Mo[2] - (o[0] * F[1] - o[1] * F[0]) + drho[2];
            dth[i] = wj[i][0] * t0 + wj[i][1] * t1 + wj[i][2] * t2;
        } else {
            dth[i] = wj[i][0] * F[0] + wj[i][1] * F[1] + wj[i][2] * F[2];
        }
    }
    if (R->identity) for (i = 0; i < dof; i++) grad[i] = dth[i];
    else for (j = 0; j < dof; j++) {
        double sg = 0.0;
        for (i = 0; i < R->nth; i++) if (R->A[i][j] != 0.0) sg += R->A[i][j] * dth[i];
        grad[j] = sg;
    }
    return total;
bad:
    for (i = 0; i < dof; i++) grad[i] = NAN;
    if (terms) terms[0] = terms[1] = terms[2] = NAN;
    return NAN;
}

"""

C_BASE_3 = r"""
/* N configurations q (N x dof) against targets (N x 13; stride 0 repeats one target);
   terms (N x 3: eps_s, eps_o, eps_ee) may be NULL. Blocks of LANES through eval_lanes
   (native_lanes_src), the rest through eval_one. */
void ocra_eval(const Robot* R, int N, const double* q, const double* tgt, int tgt_stride, double* f, double* g, double* terms) {
    int i = 0;
    const size_t n = R->dof;
    for (; i + LANES <= N; i += LANES)
        eval_lanes16(R, q + i * n, tgt + (size_t)i * tgt_stride, tgt_stride, f + i, g + i * n, terms ? terms + (size_t)i * 3 : 0);
    for (; i < N; i++)
        f[i] = eval_one(R, q + i * n, tgt + (size_t)i * tgt_stride, g + i * n, terms ? terms + (size_t)i * 3 : 0);
}

/* ---------------------------------------------------------------- multi-start L-BFGS */
static double eval_z(const Robot* R, const double* z, const double* tgt, double* gz) {
    double q[MAXD], gq[MAXD], f;
    int j;
    for (j = 0; j < R->dof; j++) q[j] = R->bounded[j] ? R->c[j] + R->r[j] * sin(z[j]) : z[j];
    f = eval_one(R, q, tgt, gq, 0);
    for (j = 0; j < R->dof; j++) gz[j] = R->bounded[j] ? (gq[j] * R->r[j]) * cos(z[j]) : gq[j];
    return f;
}

/* eval_z of the points Z[idx[i]] (i < cnt), into F[idx[i]] and G[idx[i]]: blocks of LANES
   through eval_lanes (a partial block padded with its last point), a few points one by one. */
#define BATCH_MIN 4
static void eval_z_batch(const Robot* R, int cnt, const int* idx, const double* Z, const double* tgt, double* F, double* G) {
    const int n = R->dof;
    int b0, l, j;
    if (cnt < BATCH_MIN) {
        for (b0 = 0; b0 < cnt; b0++) F[idx[b0]] = eval_z(R, Z + (size_t)idx[b0] * n, tgt, G + (size_t)idx[b0] * n);
        return;
    }
    for (b0 = 0; b0 < cnt; b0 += LANES) {
        double Qb[LANES * MAXD], Gb[LANES * MAXD], Fb[LANES], zl[MAXD][LANES], sz[MAXD][LANES], cz[MAXD][LANES];
        const int nb = cnt - b0 < LANES ? cnt - b0 : LANES, width = nb <= 8 ? 8 : LANES;
        for (l = 0; l < LANES; l++) {
            const double* zz = Z + (size_t)idx[b0 + (l < nb ? l : nb - 1)] * n;
            for (j = 0; j < n; j++) zl[j][l] = zz[j];
        }
        for (j = 0; j < n; j++) {  /* the sine variables' sin and cos, vectorised */
            _Pragma("omp simd") for (l = 0; l < LANES; l++) sz[j][l] = sin(zl[j][l]);
            _Pragma("omp simd") for (l = 0; l < LANES; l++) cz[j][l] = cos(zl[j][l]);
        }
        for (l = 0; l < width; l++)
            for (j = 0; j < n; j++) Qb[l * n + j] = R->bounded[j] ? R->c[j] + R->r[j] * sz[j][l] : zl[j][l];
        if (width == 8) eval_lanes8(R, Qb, tgt, 0, Fb, Gb, 0);
        else eval_lanes16(R, Qb, tgt, 0, Fb, Gb, 0);
        for (l = 0; l < nb; l++) {
            const int s = idx[b0 + l];
            F[s] = Fb[l];
            for (j = 0; j < n; j++) G[(size_t)s * n + j] = R->bounded[j] ? (Gb[l * n + j] * R->r[j]) * cz[j][l] : Gb[l * n + j];
        }
    }
}

static double initial_gamma(double f, const double* g, int n, double initial_step) {
    double gg = 0.0, a, b;
    int j;
    for (j = 0; j < n; j++) gg += g[j] * g[j];
    if (gg < 1e-300) gg = 1e-300;
    a = 2 * (f > 0 ? f : 0) / gg;
    b = initial_step / sqrt(gg);
    return a < b ? a : b;
}

typedef struct {
    int max_iter, M, check_every, n_restarts;
    double c1, backtrack, ftol_rel, ftol_abs, gtol, initial_step, restart_progress;
} LbfgsParams;

/* one frame: K starts in lockstep (restarts compare them); z (K x n) in/out, f (K) out */
static int lbfgs_frame(const Robot* R, const LbfgsParams* P, int K, const double* tgt, double* z, double* f,
                       const int* restart_at, const double* zr, size_t zr_stride) {
    const int n = R->dof, M = P->M;
    int s, it, k, j, used = 0, iters = 0;
    double* g = calloc((size_t)K * n, sizeof(double));
    double* S = calloc((size_t)K * M * n, sizeof(double));
    double* Y = calloc((size_t)K * M * n, sizeof(double));
    double* rho = calloc((size_t)K * M, sizeof(double));
    double* gam = calloc(K, sizeof(double));
    double* alp = calloc(K, sizeof(double));
    double* fmark = calloc(K, sizeof(double));
    int* head = calloc(K, sizeof(int));
    int* active = calloc(K, sizeof(int));
    double* ZT = calloc((size_t)K * n, sizeof(double));  /* this iteration's trial points, */
    double* GT = calloc((size_t)K * n, sizeof(double));  /* their gradients, */
    double* FT = calloc(K, sizeof(double));              /* losses */
    double* GD = calloc(K, sizeof(double));              /* and directional derivatives */
    int* idx = calloc(K, sizeof(int));
    double qv[MAXD], rr[MAXD], d[MAXD], a[64];
    for (s = 0; s < K; s++) idx[s] = s;
    eval_z_batch(R, K, idx, z, tgt, f, g);  /* every start, together */
    for (s = 0; s < K; s++) {
        gam[s] = initial_gamma(f[s], g + s * n, n, P->initial_step);
        alp[s] = 1.0;
        active[s] = isfinite(f[s]);
        fmark[s] = f[s];
        head[s] = M - 1;
    }
    for (it = 1; it <= P->max_iter; it++) {
        iters = it;
        /* A: every active start's direction and trial point. An inactive start (stopped) changes
           nothing that matters again: only a restart revives it, and that resets its curvature
           memory and step; so it is skipped here and in C. */
        for (s = 0; s < K; s++) {
            if (!active[s]) continue;
            double *zs = z + s * n, *gs = g + s * n, *Ss = S + (size_t)s * M * n, *Ys = Y + (size_t)s * M * n, *rs = rho + s * M;
            double gd, *zt = ZT + (size_t)s * n;
            for (j = 0; j < n; j++) qv[j] = gs[j];
            for (k = 0; k < M; k++) {
                int i = head[s] - k < 0 ? head[s] - k + M : head[s] - k;  /* (head - k) mod M, 0 <= k < M */
                double dot = 0.0;
                for (j = 0; j < n; j++) dot += Ss[i * n + j] * qv[j];
                a[k] = rs[i] * dot;
                for (j = 0; j < n; j++) qv[j] -= a[k] * Ys[i * n + j];
            }
            for (j = 0; j < n; j++) rr[j] = gam[s] * qv[j];
            for (k = M - 1; k >= 0; k--) {
                int i = head[s] - k < 0 ? head[s] - k + M : head[s] - k;  /* (head - k) mod M, 0 <= k < M */
                double dot = 0.0, bi;
                for (j = 0; j < n; j++) dot += Ys[i * n + j] * rr[j];
                bi = rs[i] * dot;
                for (j = 0; j < n; j++) rr[j] += Ss[i * n + j] * (a[k] - bi);
            }
            gd = 0.0;
            for (j = 0; j < n; j++) { d[j] = -rr[j]; gd += gs[j] * d[j]; }
            if (!(gd < 0)) for (j = 0; j < n; j++) d[j] = -gam[s] * gs[j];
            for (j = 0; j < n; j++) zt[j] = zs[j] + alp[s] * d[j];
            gd = 0.0;
            for (j = 0; j < n; j++) gd += gs[j] * (zt[j] - zs[j]);
            GD[s] = gd / alp[s];
        }
        /* B: the active starts' trial points evaluated together (inactive ones change nothing) */
        {
            int na = 0;
            for (s = 0; s < K; s++) if (active[s]) idx[na++] = s;
            eval_z_batch(R, na, idx, ZT, tgt, FT, GT);
        }
        /* C: accept or shrink, curvature pair, convergence: each start on its own */
        for (s = 0; s < K; s++) {
            if (!active[s]) continue;
            double *zs = z + s * n, *gs = g + s * n, *Ss = S + (size_t)s * M * n, *Ys = Y + (size_t)s * M * n, *rs = rho + s * M;
            double *zt = ZT + (size_t)s * n, *gt = GT + (size_t)s * n;
            double gd = GD[s], ft = FT[s], sy, ss, yy, fs = f[s];
            int accept, pair, small_gain, stuck, at_floor, anyrho;
            accept = active[s] && isfinite(ft) && (ft <= fs + P->c1 * alp[s] * gd);
            if (accept) for (j = 0; j < n; j++) if (!isfinite(gt[j])) { accept = 0; break; }
            sy = ss = yy = 0.0;
            for (j = 0; j < n; j++) {
                double sj = zt[j] - zs[j], yj = gt[j] - gs[j];
                sy += sj * yj; ss += sj * sj; yy += yj * yj;
            }
            pair = accept && (sy > 1e-16 * sqrt(ss) * sqrt(yy));
            head[s] = (head[s] + 1) % M;
            for (j = 0; j < n; j++) {
                Ss[head[s] * n + j] = pair ? zt[j] - zs[j] : 0.0;
                Ys[head[s] * n + j] = pair ? gt[j] - gs[j] : 0.0;
            }
            rs[head[s]] = pair ? 1.0 / sy : 0.0;
            if (pair) gam[s] = sy / yy;
            small_gain = accept && ((fs - ft) <= P->ftol_rel * fabs(fs) + P->ftol_abs);
            if (accept) {
                for (j = 0; j < n; j++) { zs[j] = zt[j]; gs[j] = gt[j]; }
                f[s] = ft;
                alp[s] = 1.0;
            } else {
                alp[s] *= P->backtrack;
            }
            stuck = alp[s] < 1e-10;
            anyrho = 0;
            if (stuck) for (k = 0; k < M; k++) if (rs[k] != 0.0) anyrho = 1;
            at_floor = stuck && !anyrho;
            if (stuck) {
                for (k = 0; k < M; k++) rs[k] = 0.0;
                gam[s] = initial_gamma(f[s], gs, n, P->initial_step);
                alp[s] = 1.0;
            }
            {
                double gmax = 0.0;
                for (j = 0; j < n; j++) if (fabs(gs[j]) > gmax) gmax = fabs(gs[j]);
                active[s] = active[s] && !small_gain && !at_floor && !(gmax < P->gtol) && !(f[s] <= P->ftol_abs);
            }
        }
        /* restarts, per frame */
        int any_active = 0, idle;
        for (s = 0; s < K; s++) any_active |= active[s];
        idle = P->check_every > 0 && it % P->check_every == 0 && !any_active;
        if (used < P->n_restarts && (it == restart_at[used] || idle)) {
            double fb = INFINITY;
            int any_redo = 0;
            for (s = 0; s < K; s++) if (f[s] < fb) fb = f[s];
            int nr = 0, r;
            for (s = 0; s < K; s++) {
                int worse = f[s] > fb + 1e-12 + 1e-6 * fabs(fb);
                int stalled = (fmark[s] - f[s]) <= P->restart_progress * fabs(fmark[s]);
                int redo = (worse && stalled) || !isfinite(f[s]);
                if (!redo) continue;
                any_redo = 1;
                memcpy(z + s * n, zr + used * zr_stride + (size_t)s * n, sizeof(double) * n);
                idx[nr++] = s;
            }
            eval_z_batch(R, nr, idx, z, tgt, f, g);  /* the new starts, together */
            for (r = 0; r < nr; r++) {
                s = idx[r];
                for (k = 0; k < M; k++) rho[s * M + k] = 0.0;
                gam[s] = initial_gamma(f[s], g + s * n, n, P->initial_step);
                alp[s] = 1.0;
                active[s] = active[s] || isfinite(f[s]);
            }
            used++;
            for (s = 0; s < K; s++) fmark[s] = f[s];
            idle = idle && !any_redo;
        }
        if (idle) break;
    }
    free(g); free(S); free(Y); free(rho); free(gam); free(alp); free(fmark); free(head); free(active);
    free(ZT); free(GT); free(FT); free(GD); free(idx);
    return iters;
}

/* B frames x K starts, one after the other (callers run chunks of frames in parallel threads).
   tgt (B x 13); z (B x K x n) in/out; f (B x K) out; zr (R x zr_frames x K x n);
   ip: max_iter, M, check_every, n_restarts; dp: c1, backtrack, ftol_rel, ftol_abs, gtol, initial_step, restart_progress */
void ocra_lbfgs(const Robot* R, int B, int K, const double* tgt, double* z, double* f, const int* restart_at, const double* zr,
                int zr_frames, const int* ip, const double* dp, int* iters) {
    LbfgsParams P;
    int b;
    P.max_iter = ip[0]; P.M = ip[1]; P.check_every = ip[2]; P.n_restarts = ip[3];
    P.c1 = dp[0]; P.backtrack = dp[1]; P.ftol_rel = dp[2]; P.ftol_abs = dp[3]; P.gtol = dp[4]; P.initial_step = dp[5];
    P.restart_progress = dp[6];
    if (P.M > 64) P.M = 64;
    /* zr holds the restart starts of zr_frames frames per restart (this call's B frames are its first B) */
    const size_t n = R->dof, zr_stride = (size_t)zr_frames * K * n;
    for (b = 0; b < B; b++)
        iters[b] = lbfgs_frame(R, &P, K, tgt + (size_t)b * 13, z + (size_t)b * K * n, f + (size_t)b * K, restart_at,
                               zr + (size_t)b * K * n, zr_stride);
}

/* Propagation along a sequence: frames a..b-1 in order (step +1 or -1); frame k is re-solved from
   two starts, its own best z and the (updated) best z of the frame before it in the sweep order,
   and keeps the better result. z (T x n) and f (T) in/out; tgt (T x 13). Returns the number of
   frames where the predecessor's start won by more than 1e-12 + 1e-6 |f| over the frame's own
   (a basin carried over from the neighbour, not further polish of the frame's own).
   ip[4] = 1 (predecessor only): frame k is solved from its predecessor's z alone (unless that
   equals its own), and keeps the better of its old and new results. */
int ocra_sweep(const Robot* R, int a, int b, int step, const double* tgt, double* z, double* f, const int* ip, const double* dp) {
    LbfgsParams P;
    const int n = R->dof, pred_only = ip[4];
    int k, j, dummy = 0, improved = 0;
    double zz[2 * MAXD], ff[2], f0;
    P.max_iter = ip[0]; P.M = ip[1]; P.check_every = ip[2]; P.n_restarts = 0;
    P.c1 = dp[0]; P.backtrack = dp[1]; P.ftol_rel = dp[2]; P.ftol_abs = dp[3]; P.gtol = dp[4]; P.initial_step = dp[5];
    P.restart_progress = dp[6];
    if (P.M > 64) P.M = 64;
    for (k = (step > 0 ? a + 1 : b - 2); step > 0 ? k < b : k >= a; k += step) {
        const int prev = k - step;
        if (pred_only) {
            double dmax = 0.0;
            for (j = 0; j < n; j++) {
                double d = fabs(z[(size_t)k * n + j] - z[(size_t)prev * n + j]);
                if (d > dmax) dmax = d;
            }
            if (dmax == 0.0 && isfinite(f[k])) continue;  /* the same start: nothing new */
            for (j = 0; j < n; j++) zz[j] = z[(size_t)prev * n + j];
            lbfgs_frame(R, &P, 1, tgt + (size_t)k * 13, zz, ff, &dummy, zz, 0);
            if (isfinite(ff[0]) && (!isfinite(f[k]) || ff[0] < f[k] - 1e-12 - 1e-6 * fabs(f[k]))) {
                f[k] = ff[0];
                memcpy(z + (size_t)k * n, zz, sizeof(double) * n);
                improved++;
            }
            continue;
        }
        for (j = 0; j < n; j++) { zz[j] = z[(size_t)k * n + j]; zz[n + j] = z[(size_t)prev * n + j]; }
        lbfgs_frame(R, &P, 2, tgt + (size_t)k * 13, zz, ff, &dummy, zz, 0);
        f0 = f[k];
        for (j = 0; j < 2; j++) {
            if (ff[j] < f[k] || !isfinite(f[k])) {
                f[k] = ff[j];
                memcpy(z + (size_t)k * n, zz + j * n, sizeof(double) * n);
            }
        }
        improved += isfinite(ff[1]) && (!isfinite(ff[0]) || ff[1] < ff[0] - 1e-12 - 1e-6 * fabs(ff[0])) && f[k] < f0;
    }
    return improved;
}

/* Best-case arithmetic rate of this CPU for the floor estimate: x[i] <- x[i] * 0.999 + 0.001,
   depth times, on independent elements (blocks of 64 kept in registers); 2 operations a step.
   Scalar: as straight-line C computes (one element per instruction); SIMD: vectorised. */
#define PEAK_BODY \
    int i0, j, d; \
    for (i0 = 0; i0 + 64 <= n; i0 += 64) { \
        double a[64]; \
        for (j = 0; j < 64; j++) a[j] = x[i0 + j]; \
        for (d = 0; d < depth; d++) for (j = 0; j < 64; j++) a[j] = a[j] * 0.999 + 0.001; \
        for (j = 0; j < 64; j++) x[i0 + j] = a[j]; \
    }
__attribute__((optimize("no-tree-vectorize"))) void ocra_peak_scalar(int n, int depth, double* x) { PEAK_BODY }
__attribute__((optimize("O3", "tree-vectorize"))) void ocra_peak_simd(int n, int depth, double* x) { PEAK_BODY }
"""

C_SOURCE = C_BASE_1 + C_HEADER + C_BASE_2 + C_LANES + C_BASE_3 + C_POOL
