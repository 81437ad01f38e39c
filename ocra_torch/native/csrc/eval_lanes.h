/* The one evaluation of the OCRA loss in C: FK, loss terms and analytic gradient, for LANES
   configurations at once. A template: eval.c includes it once per width, with LANES defined
   (16 for batches, 8 for the K starts of a frame, 1 for one configuration).

   The maths is that of ocra_torch.objective (model.fk composed with ocra_terms, the gradient
   by hand through the geometric Jacobian): the aligned chain product, the loss terms in the
   same order, the same choices at the special points (a distance exactly 0, a degenerate
   segment, the quaternion formula). Every scalar is an array over LANES configurations and
   every operation a loop over them (LL: `#pragma omp simd`, compiled with -fopenmp-simd):
   branches are selects, so each loop becomes SIMD instructions, and sin, cos, atan2, exp, log
   and pow call libmvec (vecmath.h). At LANES = 1 the loops are plain scalar code. */

#ifndef LANES
#error "define LANES before including eval_lanes.h"
#endif

#define LANED_CAT_(name, w) name##w
#define LANED_CAT(name, w) LANED_CAT_(name, w)
#define LANED(name) LANED_CAT(name, LANES) /* eval_lanes -> eval_lanes16 */
#define LL _Pragma("omp simd") for (l = 0; l < LANES; l++)

/* soft minimum cd over n distances d[i][l] (dinv: their inverses, 0 where d = 0) and its
   weights w[i][l] = dcd/dd: log-sum-exp (reference) or the p-norm of the ratios lo/d (exact) */
static void LANED(softmin_lanes)(const Robot* R, double d[][LANES], double dinv[][LANES], int n, double w[][LANES], double* cd) {
    int i, l;
    double lo[LANES], s[LANES];
    LL lo[l] = d[0][l];
    for (i = 1; i < n; i++) LL lo[l] = d[i][l] < lo[l] ? d[i][l] : lo[l];
    LL s[l] = 0.0;
    if (R->reference) {
        const double k = R->k;
        for (i = 0; i < n; i++) LL { w[i][l] = exp(-k * (d[i][l] - lo[l])); s[l] += w[i][l]; }
        double is[LANES];
        LL is[l] = 1.0 / s[l];
        for (i = 0; i < n; i++) LL w[i][l] *= is[l];
        LL cd[l] = -(log(s[l]) - k * lo[l]) / k;
    } else {
        const double p = R->p, e = -1.0 / R->p;
        double rr[2 * MAXM][LANES], scale[LANES];
        for (i = 0; i < n; i++) LL rr[i][l] = d[i][l] == 0.0 ? 1.0 : lo[l] * dinv[i][l];
        if (p == 6.0) for (i = 0; i < n; i++) LL { double x2 = rr[i][l] * rr[i][l]; s[l] += x2 * x2 * x2; }
        else for (i = 0; i < n; i++) LL s[l] += pow(rr[i][l], p);
        if (p == 6.0 && n <= 32) LL {
            /* s^(-1/6) for s in [1, n]: t = s^(-1/2), y ~ t^(1/3) by a quartic fitted on [32^(-1/2), 1]
               (0.3 % off), then 3 Newton steps on y^-6 = s (within 2 ulp of pow; no libm call) */
            double t = 1.0 / sqrt(s[l]);
            double y = (((-0.45875073383502674 * t + 1.4307914505894332) * t - 1.8305044999338962) * t
                        + 1.5126179742104113) * t + 0.3451061429523638;
            for (int it = 0; it < 3; it++) { double y3 = y * y * y; y = y * (7.0 - s[l] * (y3 * y3)) * (1.0 / 6.0); }
            scale[l] = y;
        }
        else LL scale[l] = pow(s[l], e);
        if (p == 6.0) for (i = 0; i < n; i++) LL {
            double x = rr[i][l] * scale[l], x2 = x * x;
            w[i][l] = d[i][l] == 0.0 ? 0.0 : x2 * x2 * x2 * x;
        }
        else for (i = 0; i < n; i++) LL w[i][l] = d[i][l] == 0.0 ? 0.0 : pow(rr[i][l] * scale[l], p + 1.0);
        LL cd[l] = lo[l] * scale[l];
    }
}

/* distance of points p to segments a + t u, t clipped to [0, 1] (|u|^2 <= 1e-6: from a);
   a, u, uu = |u|^2 and its inverse per lane; out: d, 1/d (0 where d = 0), t and the unit normal */
static void LANED(seg_lanes)(const double p[3][LANES], const double a[3][LANES], const double u[3][LANES], const double* uu,
                      const double* inv_uu, double* d, double* dinv, double* t, double nh[3][LANES]) {
    int l;
    LL {
        double ap0 = p[0][l] - a[0][l], ap1 = p[1][l] - a[1][l], ap2 = p[2][l] - a[2][l];
        double tt = (ap0 * u[0][l] + ap1 * u[1][l] + ap2 * u[2][l]) * inv_uu[l];
        tt = tt < 0.0 ? 0.0 : (tt > 1.0 ? 1.0 : tt);
        tt = uu[l] <= 1e-6 ? 0.0 : tt;
        double v0 = ap0 - tt * u[0][l], v1 = ap1 - tt * u[1][l], v2 = ap2 - tt * u[2][l];
        double d2 = v0 * v0 + v1 * v1 + v2 * v2, dd = sqrt(d2);
        double inv = d2 == 0.0 ? 0.0 : 1.0 / dd;
        d[l] = dd; dinv[l] = inv; t[l] = tt;
        nh[0][l] = v0 * inv; nh[1][l] = v1 * inv; nh[2][l] = v2 * inv;
    }
}

/* LANES configurations: q (LANES x dof), tgt (LANES x TGT_SIZE, stride ts), f (LANES),
   g (LANES x dof), terms (LANES x TERMS_SIZE) or NULL */
void LANED(eval_lanes)(const Robot* R, const double* q, const double* tgt, int ts, double* f, double* g, double* terms) {
    int i, j, c, k, kf, l;
    const int m = R->m, dof = R->dof, ns = R->m - 1;
    double Q[MAXD][LANES], th[MAXD][LANES], T[TGT_SIZE][LANES], bad[LANES];
    double Rm[9][LANES], p[3][LANES], wj[MAXD][3][LANES], oj[MAXD][3][LANES];
    double P[MAXM][3][LANES], pos[MAXF][3][LANES];
    /* transpose in */
    LL bad[l] = 0.0;
    for (j = 0; j < dof; j++) LL { Q[j][l] = q[(size_t)l * dof + j]; bad[l] += isfinite(Q[j][l]) ? 0.0 : 1.0; }
    for (j = 0; j < TGT_SIZE; j++) LL { T[j][l] = tgt[(size_t)l * ts + j]; bad[l] += isfinite(T[j][l]) ? 0.0 : 1.0; }
    for (i = 0; i < R->nth; i++) {
        if (R->identity) { LL th[i][l] = Q[i][l]; continue; }
        LL th[i][l] = R->b[i];
        for (j = 0; j < dof; j++) if (R->A[i][j] != 0.0) { const double a = R->A[i][j]; LL th[i][l] += a * Q[j][l]; }
    }
    /* FK: aligned chain product */
    LL { Rm[0][l] = Rm[4][l] = Rm[8][l] = 1.0; Rm[1][l] = Rm[2][l] = Rm[3][l] = Rm[5][l] = Rm[6][l] = Rm[7][l] = 0.0;
         p[0][l] = p[1][l] = p[2][l] = 0.0; }
    for (c = 0; c < 3; c++) LL pos[0][c][l] = 0.0;
    int nj = 0;
    for (kf = 1; kf < R->nf; kf++) {
        const double* G = R->G[kf];
        const double* t = R->pt[kf];
        double M[9][LANES];
        LL {
            double np0 = p[0][l] + Rm[0][l] * t[0] + Rm[1][l] * t[1] + Rm[2][l] * t[2];
            double np1 = p[1][l] + Rm[3][l] * t[0] + Rm[4][l] * t[1] + Rm[5][l] * t[2];
            double np2 = p[2][l] + Rm[6][l] * t[0] + Rm[7][l] * t[1] + Rm[8][l] * t[2];
            p[0][l] = np0; p[1][l] = np1; p[2][l] = np2;
        }
        for (i = 0; i < 3; i++) for (j = 0; j < 3; j++)
            LL M[3 * i + j][l] = Rm[3 * i][l] * G[j] + Rm[3 * i + 1][l] * G[3 + j] + Rm[3 * i + 2][l] * G[6 + j];
        if (R->kind[kf] == REVOLUTE) {
            double cs[LANES], sn[LANES];
            const int ti = R->ti[kf];
            LL cs[l] = cos(th[ti][l]);
            LL sn[l] = sin(th[ti][l]);
            for (i = 0; i < 3; i++) LL {
                double a0 = M[3 * i][l], a1 = M[3 * i + 1][l];
                M[3 * i][l] = a0 * cs[l] + a1 * sn[l];
                M[3 * i + 1][l] = a1 * cs[l] - a0 * sn[l];
            }
        } else if (R->kind[kf] == PRISMATIC) {
            const int ti = R->ti[kf];
            LL { double v = th[ti][l]; p[0][l] += v * M[2][l]; p[1][l] += v * M[5][l]; p[2][l] += v * M[8][l]; }
        }
        if (R->kind[kf] != FIXED) {
            LL { wj[nj][0][l] = M[2][l]; wj[nj][1][l] = M[5][l]; wj[nj][2][l] = M[8][l];
                 oj[nj][0][l] = p[0][l]; oj[nj][1][l] = p[1][l]; oj[nj][2][l] = p[2][l]; }
            nj++;
        }
        for (i = 0; i < 9; i++) LL Rm[i][l] = M[i][l];
        for (c = 0; c < 3; c++) LL pos[kf][c][l] = p[c][l];
    }
    for (j = 0; j < m; j++) for (c = 0; c < 3; c++) LL P[j][c][l] = pos[R->chain[j]][c][l];
    if (R->has_cee) {
        double M[9][LANES];
        const double* C = R->CeeT;
        for (i = 0; i < 3; i++) for (j = 0; j < 3; j++)
            LL M[3 * i + j][l] = Rm[3 * i][l] * C[j] + Rm[3 * i + 1][l] * C[3 + j] + Rm[3 * i + 2][l] * C[6 + j];
        for (i = 0; i < 9; i++) LL Rm[i][l] = M[i][l];
    }
    /* lengths */
    double lenH[LANES], length[LANES], inv_len[LANES], segA[MAXM][3][LANES], segU[MAXM][3][LANES], segUU[MAXM][LANES];
    double segIUU[MAXM][LANES], segUh[MAXM][3][LANES];
    LL {
        double u0 = T[TGT_ELBOW][l] - T[TGT_SHOULDER][l], u1 = T[TGT_ELBOW + 1][l] - T[TGT_SHOULDER + 1][l];
        double u2 = T[TGT_ELBOW + 2][l] - T[TGT_SHOULDER + 2][l];
        double v0 = T[TGT_HAND][l] - T[TGT_ELBOW][l], v1 = T[TGT_HAND + 1][l] - T[TGT_ELBOW + 1][l];
        double v2 = T[TGT_HAND + 2][l] - T[TGT_ELBOW + 2][l];
        lenH[l] = sqrt(u0 * u0 + u1 * u1 + u2 * u2) + sqrt(v0 * v0 + v1 * v1 + v2 * v2);
        length[l] = lenH[l];
    }
    for (i = 0; i < ns; i++) {
        for (c = 0; c < 3; c++) LL { segA[i][c][l] = P[i][c][l]; segU[i][c][l] = P[i + 1][c][l] - P[i][c][l]; }
        LL {
            double uu = segU[i][0][l] * segU[i][0][l] + segU[i][1][l] * segU[i][1][l] + segU[i][2][l] * segU[i][2][l];
            double nu = sqrt(uu), inv = nu > 0 ? 1.0 / nu : 0.0;
            segUU[i][l] = uu;
            segIUU[i][l] = 1.0 / uu;
            length[l] += nu;
            segUh[i][0][l] = segU[i][0][l] * inv; segUh[i][1][l] = segU[i][1][l] * inv; segUh[i][2][l] = segU[i][2][l] * inv;
        }
    }
    LL { length[l] += 1e-8; inv_len[l] = 1.0 / length[l]; }
    /* chain distances: elbow, hand -> robot segments; robot points -> human segments */
    double cds[MAXM + 2][LANES], coef[MAXM + 2][LANES];
    double dA[2][MAXM][LANES], iA[2][MAXM][LANES], tA[2][MAXM][LANES], nA[2][MAXM][3][LANES], wA[2][MAXM][LANES];
    double dB[MAXM][2][LANES], iB[MAXM][2][LANES], nB[MAXM][2][3][LANES], wB[MAXM][2][LANES], tB[LANES];
    int pi;
    for (pi = 0; pi < 2; pi++) {  /* elbow, then hand */
        const int at = pi == 0 ? TGT_ELBOW : TGT_HAND;
        double pt_[3][LANES];
        for (c = 0; c < 3; c++) LL pt_[c][l] = T[at + c][l];
        for (i = 0; i < ns; i++) LANED(seg_lanes)((const double(*)[LANES])pt_, (const double(*)[LANES])segA[i], (const double(*)[LANES])segU[i],
                                           segUU[i], segIUU[i], dA[pi][i], iA[pi][i], tA[pi][i], nA[pi][i]);
        LANED(softmin_lanes)(R, dA[pi], iA[pi], ns, wA[pi], cds[pi]);
    }
    {
        double hA[2][3][LANES], hU[2][3][LANES], hUU[2][LANES], hIUU[2][LANES];
        for (c = 0; c < 3; c++) LL {
            hA[0][c][l] = T[TGT_SHOULDER + c][l]; hU[0][c][l] = T[TGT_ELBOW + c][l] - T[TGT_SHOULDER + c][l];
            hA[1][c][l] = T[TGT_ELBOW + c][l]; hU[1][c][l] = T[TGT_HAND + c][l] - T[TGT_ELBOW + c][l];
        }
        for (i = 0; i < 2; i++) LL {
            hUU[i][l] = hU[i][0][l] * hU[i][0][l] + hU[i][1][l] * hU[i][1][l] + hU[i][2][l] * hU[i][2][l];
            hIUU[i][l] = 1.0 / hUU[i][l];
        }
        for (j = 0; j < m; j++) {
            for (i = 0; i < 2; i++) LANED(seg_lanes)((const double(*)[LANES])P[j], (const double(*)[LANES])hA[i], (const double(*)[LANES])hU[i],
                                              hUU[i], hIUU[i], dB[j][i], iB[j][i], tB, nB[j][i]);
            LANED(softmin_lanes)(R, dB[j], iB[j], 2, wB[j], cds[2 + j]);
        }
    }
    const int ncd = m + 2;
    double eps_s[LANES];
    if (R->reference) {
        LL eps_s[l] = 0.0;
        for (i = 0; i < ncd; i++) LL eps_s[l] += cds[i][l];
        LL eps_s[l] *= inv_len[l];
        for (i = 0; i < ncd; i++) LL coef[i][l] = inv_len[l];
    } else {
        const double sn = sqrt((double)ncd);
        double nrm[LANES];
        LL nrm[l] = 0.0;
        for (i = 0; i < ncd; i++) LL nrm[l] += cds[i][l] * cds[i][l];
        double kc[LANES];
        LL { nrm[l] = sqrt(nrm[l]); eps_s[l] = nrm[l] * sn * inv_len[l]; kc[l] = nrm[l] != 0.0 ? sn * inv_len[l] / nrm[l] : 0.0; }
        for (i = 0; i < ncd; i++) LL coef[i][l] = kc[l] * cds[i][l];
    }
    /* EE position and orientation */
    double ee[3][LANES], dee2[LANES], dee[LANES], eps_ee[LANES], eps_o[LANES], total[LANES], drho[3][LANES];
    LL {
        ee[0][l] = P[m - 1][0][l] - T[TGT_HAND][l];
        ee[1][l] = P[m - 1][1][l] - T[TGT_HAND + 1][l];
        ee[2][l] = P[m - 1][2][l] - T[TGT_HAND + 2][l];
        dee2[l] = ee[0][l] * ee[0][l] + ee[1][l] * ee[1][l] + ee[2][l] * ee[2][l];
        dee[l] = sqrt(dee2[l]);
        eps_ee[l] = dee[l] * inv_len[l];
    }
    double yv[LANES], xv[LANES], wq[LANES], vq[3][LANES], livev[LANES];
    /* the reference floors |v|^2 at 1e-12 and is live from there; the exact loss is live above 0 */
    const double v2_floor = R->reference ? 1e-12 : 0.0, live_from = R->reference ? 1e-12 : 4.9406564584124654e-324;
    LL {
        double m00 = Rm[0][l], m01 = Rm[1][l], m02 = Rm[2][l], m10 = Rm[3][l], m11 = Rm[4][l], m12 = Rm[5][l];
        double m20 = Rm[6][l], m21 = Rm[7][l], m22 = Rm[8][l];
        double s0 = 1.0 + m00 + m11 + m22, s1 = 1.0 + m00 - m11 - m22, s2 = 1.0 - m00 + m11 - m22, s3 = 1.0 - m00 - m11 + m22;
        /* rotation matrix -> quaternion: the first largest of s0..s3 picks the formula (as
           rotations.matrix_to_quat_wxyz), as 0/1 weights: exact blends */
        double best = s0, k1 = s1 > best, k2, k3;
        best = k1 != 0.0 ? s1 : best; k2 = s2 > best;
        best = k2 != 0.0 ? s2 : best; k3 = s3 > best;
        best = k3 != 0.0 ? s3 : best;
        double c3 = k3, c2 = k2 * (1.0 - k3), c1 = k1 * (1.0 - k2) * (1.0 - k3), c0 = 1.0 - c1 - c2 - c3;
        double r = sqrt(best > 0.1 ? best : 0.1), d = 2 * r, rr = r * r;
        double a = m21 - m12, b = m02 - m20, cc = m10 - m01, e1 = m10 + m01, e2 = m02 + m20, e3 = m12 + m21;
        double id = 1.0 / d;
        double q0 = (c0 * rr + c1 * a + c2 * b + c3 * cc) * id;
        double q1 = (c0 * a + c1 * rr + c2 * e1 + c3 * e2) * id;
        double q2 = (c0 * b + c1 * e1 + c2 * rr + c3 * e3) * id;
        double q3 = (c0 * cc + c1 * e2 + c2 * e3 + c3 * rr) * id;
        double bw = T[TGT_QUAT + 3][l], bx = -T[TGT_QUAT][l], by = -T[TGT_QUAT + 1][l], bz = -T[TGT_QUAT + 2][l];
        double w = q0 * bw - q1 * bx - q2 * by - q3 * bz;
        double vx = q0 * bx + q1 * bw + q2 * bz - q3 * by;
        double vy = q0 * by - q1 * bz + q2 * bw + q3 * bx;
        double vz = q0 * bz + q1 * by - q2 * bx + q3 * bw;
        double v2 = vx * vx + vy * vy + vz * vz;
        double v2c = v2 > v2_floor ? v2 : v2_floor;
        livev[l] = v2 >= live_from ? 1.0 : 0.0;
        wq[l] = w; vq[0][l] = vx; vq[1][l] = vy; vq[2][l] = vz;
        yv[l] = sqrt(v2c);
        xv[l] = fabs(w);
    }
    LL eps_o[l] = TWO_OVER_PI * atan2(yv[l], xv[l]);
    LL total[l] = R->alpha * eps_s[l] * eps_s[l] + R->beta * eps_o[l] * eps_o[l] + R->gamma * eps_ee[l] * eps_ee[l];
    /* dL/dP_j and rho */
    double gp[MAXM][3][LANES], a_s[LANES], a_o[LANES], a_ee[LANES], dl[LANES];
    LL { a_s[l] = 2 * R->alpha * eps_s[l]; a_o[l] = 2 * R->beta * eps_o[l]; a_ee[l] = 2 * R->gamma * eps_ee[l];
         dl[l] = -(a_s[l] * eps_s[l] + a_ee[l] * eps_ee[l]) * inv_len[l]; }
    for (j = 0; j < m; j++) for (c = 0; c < 3; c++) LL gp[j][c][l] = 0.0;
    for (pi = 0; pi < 2; pi++) for (i = 0; i < ns; i++) for (c = 0; c < 3; c++) LL {
        double kk = a_s[l] * coef[pi][l] * wA[pi][i][l] * nA[pi][i][c][l];
        gp[i][c][l] -= kk * (1.0 - tA[pi][i][l]);
        gp[i + 1][c][l] -= kk * tA[pi][i][l];
    }
    for (j = 0; j < m; j++) for (i = 0; i < 2; i++) for (c = 0; c < 3; c++)
        LL gp[j][c][l] += a_s[l] * coef[2 + j][l] * wB[j][i][l] * nB[j][i][c][l];
    for (k = 0; k < m; k++) for (c = 0; c < 3; c++) LL {
        double acc = (k > 0 ? segUh[k - 1][c][l] : 0.0) - (k < m - 1 ? segUh[k][c][l] : 0.0);
        gp[k][c][l] += dl[l] * acc;
    }
    LL {
        double kk = dee2[l] != 0.0 ? a_ee[l] * inv_len[l] / dee[l] : 0.0;
        gp[m - 1][0][l] += kk * ee[0][l]; gp[m - 1][1][l] += kk * ee[1][l]; gp[m - 1][2][l] += kk * ee[2][l];
        double cy = livev[l] != 0.0 ? wq[l] / (2 * yv[l]) : 0.0;
        double sgn = wq[l] > 0 ? 1.0 : (wq[l] < 0 ? -1.0 : 0.0);
        double x = xv[l], y = yv[l];
        double ko = a_o[l] * TWO_OVER_PI * (x * cy + 0.5 * y * sgn) / (x * x + y * y);
        drho[0][l] = ko * vq[0][l]; drho[1][l] = ko * vq[1][l]; drho[2][l] = ko * vq[2][l];
    }
    /* chain rule through the FK */
    double dth[MAXD][LANES];
    for (i = 0; i < R->njoint; i++) {
        double F[3][LANES], Mo[3][LANES];
        for (c = 0; c < 3; c++) LL { F[c][l] = 0.0; Mo[c][l] = 0.0; }
        for (j = 0; j < m; j++) {
            if (!R->below[i][j]) continue;
            LL {
                F[0][l] += gp[j][0][l]; F[1][l] += gp[j][1][l]; F[2][l] += gp[j][2][l];
                Mo[0][l] += P[j][1][l] * gp[j][2][l] - P[j][2][l] * gp[j][1][l];
                Mo[1][l] += P[j][2][l] * gp[j][0][l] - P[j][0][l] * gp[j][2][l];
                Mo[2][l] += P[j][0][l] * gp[j][1][l] - P[j][1][l] * gp[j][0][l];
            }
        }
        if (R->jkind[i] == REVOLUTE) LL {
            double o0 = oj[i][0][l], o1 = oj[i][1][l], o2 = oj[i][2][l];
            double t0 = Mo[0][l] - (o1 * F[2][l] - o2 * F[1][l]) + drho[0][l];
            double t1 = Mo[1][l] - (o2 * F[0][l] - o0 * F[2][l]) + drho[1][l];
            double t2 = Mo[2][l] - (o0 * F[1][l] - o1 * F[0][l]) + drho[2][l];
            dth[i][l] = wj[i][0][l] * t0 + wj[i][1][l] * t1 + wj[i][2][l] * t2;
        } else LL {
            dth[i][l] = wj[i][0][l] * F[0][l] + wj[i][1][l] * F[1][l] + wj[i][2][l] * F[2][l];
        }
    }
    /* transpose out; a non-finite input gives NaN in every output of its lane */
    for (j = 0; j < dof; j++) {
        double gj[LANES];
        if (R->identity) LL gj[l] = dth[j][l];
        else {
            LL gj[l] = 0.0;
            for (i = 0; i < R->nth; i++) if (R->A[i][j] != 0.0) { const double a = R->A[i][j]; LL gj[l] += a * dth[i][l]; }
        }
        LL g[(size_t)l * dof + j] = bad[l] != 0.0 ? NAN : gj[l];
    }
    LL f[l] = bad[l] != 0.0 ? NAN : total[l];
    if (terms) LL {
        double* tl = terms + TERMS_SIZE * l;
        tl[TERM_EPS_S] = bad[l] != 0.0 ? NAN : eps_s[l];
        tl[TERM_EPS_O] = bad[l] != 0.0 ? NAN : eps_o[l];
        tl[TERM_EPS_EE] = bad[l] != 0.0 ? NAN : eps_ee[l];
        tl[TERM_EE_M] = bad[l] != 0.0 ? NAN : dee[l];
    }
}
#undef LL
#undef LANED
#undef LANED_CAT
#undef LANED_CAT_
