/* The branch choice of offline sequence mode (ocra_torch.offline.sequence.select_path, whose
   numpy code is the definition and the fallback): dynamic programming over each frame's
   candidates, a frame costing its loss and a step its transition cost. Here for speed: the
   numpy step costs run at tens of microseconds a frame, this loop at about one. */
#include <math.h>
#include <stdlib.h>

#include "ocra.h"

/* the cost of the step qa -> qb (n) over dt: transition_costs in sequence.py */
static double step_cost(int n, const double* qa, const double* qb, double dt, const double* vmax, const int* wrap,
                        const double* w, int retime) {
    double top = 0.0, sq = 0.0, over;
    int j;
    dt = dt > 1e-9 ? dt : 1e-9;
    for (j = 0; j < n; j++) {
        double d = qb[j] - qa[j], s;
        if (wrap[j]) d = remainder(d, 6.283185307179586476925);
        s = fabs(d) / (vmax[j] * dt);
        if (s > top) top = s;
        sq += s * s;
    }
    over = top > 1.0 ? top - 1.0 : 0.0;
    if (retime) return w[VIT_W_TIME] * over * dt;
    return w[VIT_W_SPEED] * (sq / n) + w[VIT_W_VIOLATION] * over;
}

/* q (T x K x n) candidates, loss (T x K; a non-finite loss is no candidate, a row with none a gap);
   t (T) s; vmax (n); wrap (n): 1 where a joint steps modulo 2 pi; w (VIT_SIZE weights); retime:
   the step cost is the time it adds; q_prev (n) or NULL: the state before the first frame, at
   t_prev. choice (T) out: the chosen candidate per frame, -1 in gaps. Returns 0, -1 when out of
   memory. Ties go to the lowest index, as numpy's argmin. */
OCRA_API int ocra_viterbi(int T, int K, int n, const double* q, const double* loss, const double* t, const double* vmax,
                          const int* wrap, const double* w, int retime, const double* q_prev, double t_prev, int* choice) {
    int v, a, b, last = -1, nv = 0, *idx = malloc(sizeof(int) * (T > 0 ? T : 1));
    int* back = malloc(sizeof(int) * (size_t)(T > 0 ? T : 1) * K);
    double *acc = malloc(sizeof(double) * K), *nxt = malloc(sizeof(double) * K);
    if (!idx || !back || !acc || !nxt) { free(idx); free(back); free(acc); free(nxt); return -1; }
    for (v = 0; v < T; v++) {
        choice[v] = -1;
        for (b = 0; b < K; b++) if (isfinite(loss[(size_t)v * K + b])) { idx[nv++] = v; break; }
    }
    for (v = 0; v < nv; v++) {
        const int fr = idx[v];
        const double* qb = q + (size_t)fr * K * n;
        for (b = 0; b < K; b++) {
            const double c = isfinite(loss[(size_t)fr * K + b]) ? loss[(size_t)fr * K + b] : INFINITY;
            if (v == 0) {
                acc[b] = c;
                if (q_prev) acc[b] += step_cost(n, q_prev, qb + (size_t)b * n, t[fr] - t_prev, vmax, wrap, w, retime);
                continue;
            }
            const double* qa = q + (size_t)last * K * n;
            double best = INFINITY;
            int arg = 0;
            for (a = 0; a < K; a++) {
                const double tot = acc[a] + step_cost(n, qa + (size_t)a * n, qb + (size_t)b * n, t[fr] - t[last], vmax, wrap, w, retime);
                if (tot < best) { best = tot; arg = a; }
            }
            back[(size_t)v * K + b] = arg;
            nxt[b] = best + c;
        }
        if (v > 0) for (b = 0; b < K; b++) acc[b] = nxt[b];
        last = fr;
    }
    if (nv) {
        int pick = 0;
        for (b = 1; b < K; b++) if (acc[b] < acc[pick]) pick = b;
        for (v = nv - 1; v >= 0; v--) {
            choice[idx[v]] = pick;
            if (v) pick = back[(size_t)v * K + pick];
        }
    }
    free(idx); free(back); free(acc); free(nxt);
    return 0;
}
