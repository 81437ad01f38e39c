/* The multi-start L-BFGS of ocra_torch.solvers.lbfgs_step for one frame at a time, in the sine
   variables z (q = c + r sin z for a bounded joint, q = z for a continuous one), with the
   restarts of lbfgs_multistart decided per frame; each iteration's trial points of a frame's K
   starts are evaluated together (eval_z_batch). And the sequence sweeps (ocra_sweep). */
#include <stdlib.h>
#include <string.h>

#include "ocra.h"

/* L and dL/dz of one point z (dof) against tgt (TGT_SIZE): eval_lanes1 through q(z) */
static double eval_z(const Robot* R, const double* z, const double* tgt, double* gz) {
    double q[MAXD], gq[MAXD], f;
    int j;
    for (j = 0; j < R->dof; j++) q[j] = R->bounded[j] ? R->c[j] + R->r[j] * sin(z[j]) : z[j];
    eval_lanes1(R, q, tgt, 0, &f, gq, 0);
    for (j = 0; j < R->dof; j++) gz[j] = R->bounded[j] ? (gq[j] * R->r[j]) * cos(z[j]) : gq[j];
    return f;
}

/* eval_z of the points Z[idx[i]] (i < cnt), into F[idx[i]] and G[idx[i]]: blocks of BLOCK
   through eval_lanes16 or, up to 8 points, eval_lanes8 (a partial block padded with its last
   point); below SMALL_BATCH points one by one. */
static void eval_z_batch(const Robot* R, int cnt, const int* idx, const double* Z, const double* tgt, double* F, double* G) {
    const int n = R->dof;
    int b0, l, j;
    if (cnt < SMALL_BATCH) {
        for (b0 = 0; b0 < cnt; b0++) F[idx[b0]] = eval_z(R, Z + (size_t)idx[b0] * n, tgt, G + (size_t)idx[b0] * n);
        return;
    }
    for (b0 = 0; b0 < cnt; b0 += BLOCK) {
        double Qb[BLOCK * MAXD], Gb[BLOCK * MAXD], Fb[BLOCK], zl[MAXD][BLOCK], sz[MAXD][BLOCK], cz[MAXD][BLOCK];
        const int nb = cnt - b0 < BLOCK ? cnt - b0 : BLOCK, width = nb <= 8 ? 8 : BLOCK;
        for (l = 0; l < BLOCK; l++) {
            const double* zz = Z + (size_t)idx[b0 + (l < nb ? l : nb - 1)] * n;
            for (j = 0; j < n; j++) zl[j][l] = zz[j];
        }
        for (j = 0; j < n; j++) {  /* the sine variables' sin and cos, vectorised */
            _Pragma("omp simd") for (l = 0; l < BLOCK; l++) sz[j][l] = sin(zl[j][l]);
            _Pragma("omp simd") for (l = 0; l < BLOCK; l++) cz[j][l] = cos(zl[j][l]);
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

#define MAX_HISTORY 64

/* the parameter arrays of ocra.h (LIP_*, LDP_*) as an LbfgsParams */
static LbfgsParams lbfgs_params(const int* ip, const double* dp) {
    LbfgsParams P;
    P.max_iter = ip[LIP_MAX_ITER]; P.M = ip[LIP_HISTORY]; P.check_every = ip[LIP_CHECK_EVERY];
    P.n_restarts = ip[LIP_N_RESTARTS];
    P.c1 = dp[LDP_C1]; P.backtrack = dp[LDP_BACKTRACK]; P.ftol_rel = dp[LDP_FTOL_REL]; P.ftol_abs = dp[LDP_FTOL_ABS];
    P.gtol = dp[LDP_GTOL]; P.initial_step = dp[LDP_INITIAL_STEP]; P.restart_progress = dp[LDP_RESTART_PROGRESS];
    if (P.M > MAX_HISTORY) P.M = MAX_HISTORY;
    return P;
}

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
    double qv[MAXD], rr[MAXD], d[MAXD], a[MAX_HISTORY];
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
   tgt (B x TGT_SIZE); z (B x K x n) in/out; f (B x K) out; zr (R x zr_frames x K x n);
   restart_at (n_restarts): the iterations of the scheduled restarts; ip, dp: LIP_*, LDP_* */
OCRA_API void ocra_lbfgs(const Robot* R, int B, int K, const double* tgt, double* z, double* f, const int* restart_at,
                         const double* zr, int zr_frames, const int* ip, const double* dp, int* iters) {
    const LbfgsParams P = lbfgs_params(ip, dp);
    int b;
    /* zr holds the restart starts of zr_frames frames per restart (this call's B frames are its first B) */
    const size_t n = R->dof, zr_stride = (size_t)zr_frames * K * n;
    for (b = 0; b < B; b++)
        iters[b] = lbfgs_frame(R, &P, K, tgt + (size_t)b * TGT_SIZE, z + (size_t)b * K * n, f + (size_t)b * K, restart_at,
                               zr + (size_t)b * K * n, zr_stride);
}

/* Propagation along a sequence: frames a..b-1 in order (step +1 or -1); frame k is re-solved from
   two starts, its own best z and the (updated) best z of the frame before it in the sweep order,
   and keeps the better result. z (T x n) and f (T) in/out; tgt (T x TGT_SIZE). Returns the
   number of frames where the predecessor's start won by more than 1e-12 + 1e-6 |f| over the frame's own
   (a basin carried over from the neighbour, not further polish of the frame's own).
   ip: LIP_* (n_restarts ignored: none) and ip[LIP_PRED_ONLY] = 1 (predecessor only): frame k is
   solved from its predecessor's z alone (unless that equals its own), and keeps the better of
   its old and new results; dp: LDP_*. */
OCRA_API int ocra_sweep(const Robot* R, int a, int b, int step, const double* tgt, double* z, double* f, const int* ip,
                        const double* dp) {
    LbfgsParams P = lbfgs_params(ip, dp);
    const int n = R->dof, pred_only = ip[LIP_PRED_ONLY];
    int k, j, dummy = 0, improved = 0;
    double zz[2 * MAXD], ff[2], f0;
    P.n_restarts = 0;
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
            lbfgs_frame(R, &P, 1, tgt + (size_t)k * TGT_SIZE, zz, ff, &dummy, zz, 0);
            if (isfinite(ff[0]) && (!isfinite(f[k]) || ff[0] < f[k] - 1e-12 - 1e-6 * fabs(f[k]))) {
                f[k] = ff[0];
                memcpy(z + (size_t)k * n, zz, sizeof(double) * n);
                improved++;
            }
            continue;
        }
        for (j = 0; j < n; j++) { zz[j] = z[(size_t)k * n + j]; zz[n + j] = z[(size_t)prev * n + j]; }
        lbfgs_frame(R, &P, 2, tgt + (size_t)k * TGT_SIZE, zz, ff, &dummy, zz, 0);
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


/* The live frame's warm step (ocra_torch.solvers.lbfgs_warm.WarmLbfgs.step), one call: L-BFGS
   from q0 alone, no restarts (a start on a limit moved margin of the half range inside it, as
   Reparam.z does), its solution q(z) clipped into [lo, hi]; the command: q moved at most
   dt * vmax[j] from q_last (q_last NULL or dt < 0: q itself), clipped; the loss terms at the
   command. lim: lo (dof), hi (dof), vmax (dof); ip, dp: LIP_*, LDP_* (LIP_N_RESTARTS ignored).
   Out: q and cmd (dof), out (WARM_SIZE: WARM_*), info[0] the iterations, info[1] 1 where the
   rate limit changed the command. */
OCRA_API void ocra_warm_step(const Robot* R, const double* tgt, const double* lim, double margin, const double* q0,
                             const double* q_last, double dt, const int* ip, const double* dp, double* q, double* cmd,
                             double* out, int* info) {
    LbfgsParams P = lbfgs_params(ip, dp);
    const int n = R->dof;
    const double *lo = lim, *hi = lim + n, *vmax = lim + 2 * n, one = 1.0 - margin;
    double z[MAXD], g[MAXD], f;
    int j, dummy = 0, limited = 0;
    P.n_restarts = 0;
    for (j = 0; j < n; j++) {
        if (R->bounded[j]) {
            double u = (q0[j] - R->c[j]) / (R->r[j] > 0 ? R->r[j] : 1.0);
            z[j] = asin(u < -one ? -one : (u > one ? one : u));
        } else {
            z[j] = q0[j];
        }
    }
    info[0] = lbfgs_frame(R, &P, 1, tgt, z, &f, &dummy, z, 0);
    out[WARM_F] = f;
    for (j = 0; j < n; j++) {
        double v = R->bounded[j] ? R->c[j] + R->r[j] * sin(z[j]) : z[j];
        q[j] = v < lo[j] ? lo[j] : (v > hi[j] ? hi[j] : v);  /* NaN stays NaN: the caller rejects it */
        cmd[j] = q[j];
        if (q_last && dt >= 0) {
            double s = vmax[j] * dt, d = q[j] - q_last[j];
            d = d < -s ? -s : (d > s ? s : d);
            v = q_last[j] + d;
            cmd[j] = v < lo[j] ? lo[j] : (v > hi[j] ? hi[j] : v);
            limited |= fabs(cmd[j] - q[j]) > 1e-12;
        }
    }
    info[1] = limited;
    eval_lanes1(R, cmd, tgt, 0, &out[WARM_LOSS], g, out + WARM_TERMS);
}
