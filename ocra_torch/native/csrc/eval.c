/* The evaluation, instantiated from the one template (eval_lanes.h) at the widths the callers
   use, and ocra_eval: any number of configurations in blocks of BLOCK. */
#include <string.h>

#include "ocra.h"

#define LANES 16
#include "eval_lanes.h"
#undef LANES

#define LANES 8
#include "eval_lanes.h"
#undef LANES

#define LANES 1
#include "eval_lanes.h"
#undef LANES

/* cnt < BLOCK configurations: one by one, or a padded block (SMALL_BATCH) */
static void eval_tail(const Robot* R, int cnt, const double* q, const double* tgt, int ts, double* f, double* g,
                      double* terms) {
    const int n = R->dof;
    int i, l;
    if (cnt < SMALL_BATCH) {
        for (i = 0; i < cnt; i++)
            eval_lanes1(R, q + (size_t)i * n, tgt + (size_t)i * ts, ts, f + i, g + (size_t)i * n,
                        terms ? terms + (size_t)i * TERMS_SIZE : 0);
        return;
    }
    double Qb[BLOCK * MAXD], Tb[BLOCK * TGT_SIZE], Fb[BLOCK], Gb[BLOCK * MAXD], Sb[BLOCK * TERMS_SIZE];
    const int width = cnt <= 8 ? 8 : BLOCK;
    for (l = 0; l < width; l++) {
        const int src = l < cnt ? l : cnt - 1;
        memcpy(Qb + (size_t)l * n, q + (size_t)src * n, sizeof(double) * n);
        memcpy(Tb + (size_t)l * TGT_SIZE, tgt + (size_t)src * ts, sizeof(double) * TGT_SIZE);
    }
    if (width == 8) eval_lanes8(R, Qb, Tb, TGT_SIZE, Fb, Gb, terms ? Sb : 0);
    else eval_lanes16(R, Qb, Tb, TGT_SIZE, Fb, Gb, terms ? Sb : 0);
    memcpy(f, Fb, sizeof(double) * cnt);
    memcpy(g, Gb, sizeof(double) * cnt * n);
    if (terms) memcpy(terms, Sb, sizeof(double) * cnt * TERMS_SIZE);
}

/* N configurations q (N x dof) against targets (N x TGT_SIZE; stride 0 repeats one target);
   terms (N x TERMS_SIZE) may be NULL. */
OCRA_API void ocra_eval(const Robot* R, int N, const double* q, const double* tgt, int tgt_stride, double* f, double* g,
                        double* terms) {
    int i = 0;
    const size_t n = R->dof;
    for (; i + BLOCK <= N; i += BLOCK)
        eval_lanes16(R, q + i * n, tgt + (size_t)i * tgt_stride, tgt_stride, f + i, g + i * n,
                     terms ? terms + (size_t)i * TERMS_SIZE : 0);
    if (i < N)
        eval_tail(R, N - i, q + i * n, tgt + (size_t)i * tgt_stride, tgt_stride, f + i, g + i * n,
                  terms ? terms + (size_t)i * TERMS_SIZE : 0);
}
