/* Best-case arithmetic rate of this CPU, for the benchmarks' floor estimate (native.peak_rate). */
#include "ocra.h"

/* x[i] <- x[i] * 0.999 + 0.001, depth times, on independent elements (blocks of 64 kept in
   registers); 2 operations a step. Scalar: as straight-line C computes (one element per
   instruction); SIMD: vectorised. */
#define PEAK_BODY \
    int i0, j, d; \
    for (i0 = 0; i0 + 64 <= n; i0 += 64) { \
        double a[64]; \
        for (j = 0; j < 64; j++) a[j] = x[i0 + j]; \
        for (d = 0; d < depth; d++) for (j = 0; j < 64; j++) a[j] = a[j] * 0.999 + 0.001; \
        for (j = 0; j < 64; j++) x[i0 + j] = a[j]; \
    }
OCRA_API __attribute__((optimize("no-tree-vectorize"))) void ocra_peak_scalar(int n, int depth, double* x) { PEAK_BODY }
OCRA_API __attribute__((optimize("O3", "tree-vectorize"))) void ocra_peak_simd(int n, int depth, double* x) { PEAK_BODY }
