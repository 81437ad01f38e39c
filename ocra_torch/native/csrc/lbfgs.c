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

/* eval_z of the points Z[idx[i]] (i < cnt) against their targets (tgt + idx[i] * ts: ts 0 gives
   every point the one target), into F[idx[i]] and G[idx[i]]: blocks of BLOCK through
   eval_lanes16 or, up to 8 points, eval_lanes8 (a partial block padded with its last point);
   below SMALL_BATCH points one by one. */
static void eval_z_batch(const Robot* R, int cnt, const int* idx, const double* Z, const double* tgt, int ts, double* F,
                         double* G) {
    const int n = R->dof;
    int b0, l, j;
    if (cnt < SMALL_BATCH) {
        for (b0 = 0; b0 < cnt; b0++)
            F[idx[b0]] = eval_z(R, Z + (size_t)idx[b0] * n, tgt + (size_t)idx[b0] * ts, G + (size_t)idx[b0] * n);
        return;
    }
    for (b0 = 0; b0 < cnt; b0 += BLOCK) {
        double Qb[BLOCK * MAXD], Gb[BLOCK * MAXD], Fb[BLOCK], zl[MAXD][BLOCK], sz[MAXD][BLOCK], cz[MAXD][BLOCK];
        double Tb[BLOCK * TGT_SIZE];
        const int nb = cnt - b0 < BLOCK ? cnt - b0 : BLOCK, width = nb <= 8 ? 8 : BLOCK;
        const double* tb = tgt;
        for (l = 0; l < BLOCK; l++) {
            const int s = idx[b0 + (l < nb ? l : nb - 1)];
            const double* zz = Z + (size_t)s * n;
            for (j = 0; j < n; j++) zl[j][l] = zz[j];
            if (ts) memcpy(Tb + (size_t)l * TGT_SIZE, tgt + (size_t)s * ts, sizeof(double) * TGT_SIZE);
        }
        if (ts) tb = Tb;
        for (j = 0; j < n; j++) {  /* the sine variables' sin and cos, vectorised */
            _Pragma("omp simd") for (l = 0; l < BLOCK; l++) sz[j][l] = sin(zl[j][l]);
            _Pragma("omp simd") for (l = 0; l < BLOCK; l++) cz[j][l] = cos(zl[j][l]);
        }
        for (l = 0; l < width; l++)
            for (j = 0; j < n; j++) Qb[l * n + j] = R->bounded[j] ? R->c[j] + R->r[j] * sz[j][l] : zl[j][l];
        if (width == 8) eval_lanes8(R, Qb, tb, ts ? TGT_SIZE : 0, Fb, Gb, 0);
        else eval_lanes16(R, Qb, tb, ts ? TGT_SIZE : 0, Fb, Gb, 0);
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

/* The curvature memory of K starts, kept across calls (ocra_track: a lane's from one frame to
   the next): S, Y (K x M x n), rho (K x M), gam (K), head (K); M is LbfgsParams.M. */
typedef struct {
    double *S, *Y, *rho, *gam;
    int* head;
} LbfgsMemory;

/* one frame: K starts in lockstep (restarts compare them); z (K x n) in/out, f (K) out; start s
   against tgt + s * ts (ts 0: all against one target); mem NULL, or the starts' curvature
   memory to begin from (all rho 0: none) and to leave behind */
static int lbfgs_frame(const Robot* R, const LbfgsParams* P, int K, const double* tgt, int ts, double* z, double* f,
                       const int* restart_at, const double* zr, size_t zr_stride, LbfgsMemory* mem) {
    const int n = R->dof, M = P->M;
    int s, it, k, j, used = 0, iters = 0;
    double* g = calloc((size_t)K * n, sizeof(double));
    double* S = mem ? mem->S : calloc((size_t)K * M * n, sizeof(double));
    double* Y = mem ? mem->Y : calloc((size_t)K * M * n, sizeof(double));
    double* rho = mem ? mem->rho : calloc((size_t)K * M, sizeof(double));
    double* gam = mem ? mem->gam : calloc(K, sizeof(double));
    double* alp = calloc(K, sizeof(double));
    double* fmark = calloc(K, sizeof(double));
    int* head = mem ? mem->head : calloc(K, sizeof(int));
    int* active = calloc(K, sizeof(int));
    double* ZT = calloc((size_t)K * n, sizeof(double));  /* this iteration's trial points, */
    double* GT = calloc((size_t)K * n, sizeof(double));  /* their gradients, */
    double* FT = calloc(K, sizeof(double));              /* losses */
    double* GD = calloc(K, sizeof(double));              /* and directional derivatives */
    int* idx = calloc(K, sizeof(int));
    double qv[MAXD], rr[MAXD], d[MAXD], a[MAX_HISTORY];
    for (s = 0; s < K; s++) idx[s] = s;
    eval_z_batch(R, K, idx, z, tgt, ts, f, g);  /* every start, together */
    for (s = 0; s < K; s++) {
        int remembered = 0;
        if (mem) for (k = 0; k < M; k++) remembered |= rho[s * M + k] != 0.0;
        if (!remembered) {
            gam[s] = initial_gamma(f[s], g + s * n, n, P->initial_step);
            head[s] = M - 1;
        }
        alp[s] = 1.0;
        active[s] = isfinite(f[s]);
        fmark[s] = f[s];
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
            eval_z_batch(R, na, idx, ZT, tgt, ts, FT, GT);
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
            eval_z_batch(R, nr, idx, z, tgt, ts, f, g);  /* the new starts, together */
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
    if (!mem) { free(S); free(Y); free(rho); free(gam); free(head); }
    free(g); free(alp); free(fmark); free(active);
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
        iters[b] = lbfgs_frame(R, &P, K, tgt + (size_t)b * TGT_SIZE, 0, z + (size_t)b * K * n, f + (size_t)b * K, restart_at,
                               zr + (size_t)b * K * n, zr_stride, 0);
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
            lbfgs_frame(R, &P, 1, tgt + (size_t)k * TGT_SIZE, 0, zz, ff, &dummy, zz, 0, 0);
            if (isfinite(ff[0]) && (!isfinite(f[k]) || ff[0] < f[k] - 1e-12 - 1e-6 * fabs(f[k]))) {
                f[k] = ff[0];
                memcpy(z + (size_t)k * n, zz, sizeof(double) * n);
                improved++;
            }
            continue;
        }
        for (j = 0; j < n; j++) { zz[j] = z[(size_t)k * n + j]; zz[n + j] = z[(size_t)prev * n + j]; }
        lbfgs_frame(R, &P, 2, tgt + (size_t)k * TGT_SIZE, 0, zz, ff, &dummy, zz, 0, 0);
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
   Reparam.z does), its solution q(z) clipped into [lo, hi], and the loss terms there (the
   command generator, command.jerk, moves the command toward it); and the loss terms at q_prev
   (the previous frame's solution, which the caller keeps unless q is better; NULL: none). lim:
   lo (dof), hi (dof); ip, dp: LIP_*, LDP_* (LIP_N_RESTARTS ignored). Out: q (dof), out
   (WARM_SIZE: WARM_*), info[0] the iterations. */
OCRA_API void ocra_warm_step(const Robot* R, const double* tgt, const double* lim, double margin, const double* q0,
                             const double* q_prev, const int* ip, const double* dp, double* q, double* out, int* info) {
    LbfgsParams P = lbfgs_params(ip, dp);
    const int n = R->dof;
    const double *lo = lim, *hi = lim + n, one = 1.0 - margin;
    double z[MAXD], g[MAXD], f;
    int j, dummy = 0;
    P.n_restarts = 0;
    for (j = 0; j < n; j++) {
        if (R->bounded[j]) {
            double u = (q0[j] - R->c[j]) / (R->r[j] > 0 ? R->r[j] : 1.0);
            z[j] = asin(u < -one ? -one : (u > one ? one : u));
        } else {
            z[j] = q0[j];
        }
    }
    info[0] = lbfgs_frame(R, &P, 1, tgt, 0, z, &f, &dummy, z, 0, 0);
    out[WARM_F] = f;
    for (j = 0; j < n; j++) {
        double v = R->bounded[j] ? R->c[j] + R->r[j] * sin(z[j]) : z[j];
        q[j] = v < lo[j] ? lo[j] : (v > hi[j] ? hi[j] : v);  /* NaN stays NaN: the caller rejects it */
    }
    eval_lanes1(R, q, tgt, 0, &out[WARM_LOSS], g, out + WARM_TERMS);
    if (q_prev) {
        eval_lanes1(R, q_prev, tgt, 0, &out[WARM_PREV_LOSS], g, out + WARM_PREV_TERMS);
    } else {
        for (j = WARM_PREV_LOSS; j < WARM_SIZE; j++) out[j] = NAN;
    }
}


/* Branch tracks along a sequence (ocra_torch.solvers.tracks). A job follows K lanes through
   frames first..last of the sequence (either direction), in column c of z (T x C x K x n) and
   f (T x C x K): row `first` holds its K seeds, solved, with their losses. Each later frame's
   lanes start from the frame before's solutions (their last step repeated once a lane moves on
   continuously) with that lane's L-BFGS curvature memory, so a lane follows one IK branch
   through the motion at a few iterations a frame. A lane whose joint values lie within dup_tol
   (max |dq|; the joints flagged in wrap, the continuous ones and those whose range spans a full
   turn, modulo 2 pi: q and q + 2 pi are one pose) of a lower lane's of its job at the frame before is
   a duplicate (two lanes in one basin): up to `reseed` duplicates per job and frame, and every
   lane with a non-finite loss, start afresh (no memory) from the next of the P random starts zr
   (P x n, used in turn) with the seed parameters (ip_seed, dp_seed); the other duplicates take
   their original lane's result. Each job draws from zr from its own cursor (cursors, J: in/out),
   so a job's result does not depend on the others run with it. The jobs advance in lockstep:
   the distinct lanes of every job at one step are solved in one lbfgs_frame call against their
   own frames' targets (a batch of lanes fills the SIMD blocks), with the warm parameters (ip_warm, dp_warm;
   their history length serves both; the first step from the seeds, which has no curvature memory
   yet, with the seed parameters). jobs: J x 3 ints (first, last, column); tgt (T x TGT_SIZE).
   Returns the number of lanes started afresh, or -1 on a bad job or K > MAXK. */
#define MAXK 64
static void memory_copy(LbfgsMemory* to, int a, const LbfgsMemory* from, int b, int M, int n) {
    memcpy(to->S + (size_t)a * M * n, from->S + (size_t)b * M * n, sizeof(double) * M * n);
    memcpy(to->Y + (size_t)a * M * n, from->Y + (size_t)b * M * n, sizeof(double) * M * n);
    memcpy(to->rho + (size_t)a * M, from->rho + (size_t)b * M, sizeof(double) * M);
    to->gam[a] = from->gam[b];
    to->head[a] = from->head[b];
}

static LbfgsMemory memory_new(int K, int M, int n) {
    LbfgsMemory m;
    m.S = calloc((size_t)K * M * n, sizeof(double));
    m.Y = calloc((size_t)K * M * n, sizeof(double));
    m.rho = calloc((size_t)K * M, sizeof(double));
    m.gam = calloc(K, sizeof(double));
    m.head = calloc(K, sizeof(int));
    return m;
}

static void memory_free(LbfgsMemory* m) { free(m->S); free(m->Y); free(m->rho); free(m->gam); free(m->head); }

OCRA_API int ocra_track(const Robot* R, int T, int C, int K, int J, const int* jobs, const double* tgt, double* z, double* f,
                        const double* zr, int P, int* cursors, int reseed, double dup_tol, const int* wrap, const int* ip_warm,
                        const double* dp_warm, const int* ip_seed, const double* dp_seed) {
    LbfgsParams Pw = lbfgs_params(ip_warm, dp_warm), Ps = lbfgs_params(ip_seed, dp_seed);
    const int n = R->dof, M = Pw.M, L = J * K;
    const size_t row = (size_t)C * K; /* lanes per frame row */
    int k, l, j, jb, it, steps = 0, dummy = 0, fresh = 0;
    LbfgsMemory lane, work;
    if (K > MAXK || T < 1 || J < 1) return -1;
    for (jb = 0; jb < J; jb++) {
        const int a = jobs[3 * jb], b = jobs[3 * jb + 1], c = jobs[3 * jb + 2], len = (a < b ? b - a : a - b) + 1;
        if (a < 0 || a >= T || b < 0 || b >= T || c < 0 || c >= C) return -1;
        if (len > steps) steps = len;
    }
    Pw.n_restarts = Ps.n_restarts = 0;
    Ps.M = M;
    lane = memory_new(L, M, n);  /* each lane's memory (job-major) */
    work = memory_new(L, M, n);  /* the memory of the lanes of one lbfgs_frame call */
    double* zw = malloc(sizeof(double) * (size_t)L * n);
    double* fw = malloc(sizeof(double) * L);
    double* tw = malloc(sizeof(double) * (size_t)L * TGT_SIZE);
    double* zs = malloc(sizeof(double) * (size_t)L * n);
    double* fs = malloc(sizeof(double) * L);
    double* tsd = malloc(sizeof(double) * (size_t)L * TGT_SIZE);
    int* wl = malloc(sizeof(int) * L);   /* lane (job * K + l) of each warm slot */
    int* sl = malloc(sizeof(int) * L);   /* and of each fresh slot */
    int* src = malloc(sizeof(int) * L);  /* each lane's original lane this step (itself; -1: start afresh) */
    int* cont = calloc(L, sizeof(int));  /* the lane moved on continuously at the step before */
    double* q = malloc(sizeof(double) * (size_t)K * n);
    for (it = 1; it < steps; it++) {
        int nw = 0, ns = 0;
        for (jb = 0; jb < J; jb++) {
            const int a = jobs[3 * jb], b = jobs[3 * jb + 1], c = jobs[3 * jb + 2], d = a <= b ? 1 : -1;
            const int len = d * (b - a) + 1, cur = a + d * it, prev = cur - d, base = jb * K;
            int reseeded = 0;
            if (it >= len) continue;
            const double* zp = z + (size_t)prev * row * n + (size_t)c * K * n;
            const double* fp = f + (size_t)prev * row + (size_t)c * K;
            for (k = 0; k < K; k++)
                for (j = 0; j < n; j++) q[k * n + j] = R->bounded[j] ? R->c[j] + R->r[j] * sin(zp[k * n + j]) : zp[k * n + j];
            for (l = 0; l < K; l++) {
                src[base + l] = l;
                for (k = 0; k < l && src[base + l] == l; k++) {
                    double dmax = 0.0;
                    if (src[base + k] != k) continue;  /* compare with original lanes only */
                    for (j = 0; j < n; j++) {
                        double dq = q[l * n + j] - q[k * n + j];
                        if (wrap[j]) dq = remainder(dq, 6.283185307179586476925);
                        dq = fabs(dq);
                        if (dq > dmax) dmax = dq;
                    }
                    if (dmax <= dup_tol) src[base + l] = k;
                }
                if (!isfinite(fp[l]) && src[base + l] == l) src[base + l] = -1;  /* a lost lane: start afresh */
            }
            for (l = 0; l < K; l++) {
                const int s0 = src[base + l];
                if (s0 == l) {
                    /* the lane's last step repeated when it moved on continuously at the step before */
                    const double* zpp = cont[base + l] ? z + (size_t)(prev - d) * row * n + (size_t)c * K * n + l * n : 0;
                    for (j = 0; j < n; j++) zw[(size_t)nw * n + j] = zpp ? 2 * zp[l * n + j] - zpp[j] : zp[l * n + j];
                    memcpy(tw + (size_t)nw * TGT_SIZE, tgt + (size_t)cur * TGT_SIZE, sizeof(double) * TGT_SIZE);
                    memory_copy(&work, nw, &lane, base + l, M, n);
                    wl[nw++] = base + l;
                } else if (reseeded < reseed || s0 < 0) {
                    memcpy(zs + (size_t)ns * n, zr + (size_t)(cursors[jb] % P) * n, sizeof(double) * n);
                    cursors[jb] = (cursors[jb] + 1) % P;
                    memcpy(tsd + (size_t)ns * TGT_SIZE, tgt + (size_t)cur * TGT_SIZE, sizeof(double) * TGT_SIZE);
                    sl[ns++] = base + l;
                    src[base + l] = -1;  /* solved afresh below */
                    reseeded++;
                }
            }
        }
        /* the first step from the seeds has no curvature memory yet: it takes the seed parameters */
        if (nw) lbfgs_frame(R, it == 1 ? &Ps : &Pw, nw, tw, TGT_SIZE, zw, fw, &dummy, zw, 0, &work);
        for (k = 0; k < nw; k++) memory_copy(&lane, wl[k], &work, k, M, n);
        if (ns) {
            memset(work.rho, 0, sizeof(double) * (size_t)ns * M);  /* no memory: a fresh start */
            lbfgs_frame(R, &Ps, ns, tsd, TGT_SIZE, zs, fs, &dummy, zs, 0, &work);
            for (k = 0; k < ns; k++) memory_copy(&lane, sl[k], &work, k, M, n);
        }
        for (k = 0; k < 2; k++) {  /* write the warm (k 0) and fresh (k 1) results to their frames */
            const int cnt = k ? ns : nw, *slot = k ? sl : wl;
            const double *zz = k ? zs : zw, *ff = k ? fs : fw;
            for (l = 0; l < cnt; l++) {
                const int jl = slot[l], jn = jl / K, ln = jl % K, a = jobs[3 * jn], b = jobs[3 * jn + 1], c = jobs[3 * jn + 2];
                const int cur = a + (a <= b ? 1 : -1) * it;
                memcpy(z + (size_t)cur * row * n + ((size_t)c * K + ln) * n, zz + (size_t)l * n, sizeof(double) * n);
                f[(size_t)cur * row + (size_t)c * K + ln] = ff[l];
            }
        }
        fresh += ns;
        for (l = 0; l < L; l++) cont[l] = 0;
        for (k = 0; k < nw; k++) cont[wl[k]] = 1;
        for (jb = 0; jb < J; jb++) {  /* the other duplicates: their original lane's result and memory */
            const int a = jobs[3 * jb], b = jobs[3 * jb + 1], c = jobs[3 * jb + 2], d = a <= b ? 1 : -1;
            const int len = d * (b - a) + 1, cur = a + d * it, base = jb * K;
            if (it >= len) continue;
            double* zc = z + (size_t)cur * row * n + (size_t)c * K * n;
            double* fc = f + (size_t)cur * row + (size_t)c * K;
            for (l = 0; l < K; l++) {
                const int s0 = src[base + l];
                if (s0 == l || s0 < 0) continue;
                memcpy(zc + l * n, zc + s0 * n, sizeof(double) * n);
                fc[l] = fc[s0];
                memory_copy(&lane, base + l, &lane, base + s0, M, n);
            }
        }
    }
    memory_free(&lane);
    memory_free(&work);
    free(zw); free(fw); free(tw); free(zs); free(fs); free(tsd); free(wl); free(sl); free(src); free(cont); free(q);
    return fresh;
}
