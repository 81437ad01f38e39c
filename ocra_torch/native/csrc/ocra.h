/* The native OCRA kernel: robot description, the layouts of every array the Python side
   passes in (mirrored once in ocra_torch/native/layout.py, checked at load by ocra_layout),
   and the functions the C files share. */
#ifndef OCRA_H
#define OCRA_H

#include <stddef.h>

#include "vecmath.h"

/* exported to ctypes; everything else stays inside the library (-fvisibility=hidden) */
#define OCRA_API __attribute__((visibility("default")))

#define MAXF 64 /* frames of the chain product */
#define MAXM 16 /* robot chain points */
#define MAXD 16 /* joint values (dof) and joint variables (nth) */
#define FIXED 0
#define REVOLUTE 1
#define PRISMATIC 2
#define TWO_OVER_PI 0.63661977236758134308 /* 2 / pi, as Python's 2.0 / math.pi */

/* ---- target of one frame: TGT_SIZE doubles, positions in m in the robot root frame */
#define TGT_SHOULDER 0 /* x y z */
#define TGT_ELBOW 3    /* x y z */
#define TGT_HAND 6     /* x y z */
#define TGT_QUAT 9     /* hand orientation, quaternion x y z w */
#define TGT_SIZE 13

/* ---- loss terms of one configuration (terms outputs): TERMS_SIZE doubles */
#define TERM_EPS_S 0  /* shape */
#define TERM_EPS_O 1  /* orientation */
#define TERM_EPS_EE 2 /* end-effector position, relative to the arm lengths */
#define TERM_EE_M 3   /* end-effector to hand distance, m */
#define TERMS_SIZE 4

/* ---- robot and loss (ocra_init): ip = the RIP_* header, then kind[nf], ti[nf], chain[m],
   bounded[dof]; dp = the RDP_* loss weights, then G[nf*9], pt[nf*3], CeeT[9], A[nth*dof],
   b[nth], c[dof], r[dof] */
#define RIP_NF 0        /* frames */
#define RIP_NTH 1       /* joint variables (theta = A q + b) */
#define RIP_DOF 2       /* joint values q */
#define RIP_M 3         /* robot chain points */
#define RIP_IDENTITY 4  /* 1: theta = q */
#define RIP_HAS_CEE 5   /* 1: the chain ends with a fixed rotation CeeT (ChainSpec.ee_rotation_T: the EE axis alignment undone, then the tool frame) */
#define RIP_REFERENCE 6 /* 1: the reference loss (log-sum-exp soft minimum), 0: the exact one */
#define RIP_HEADER 7
#define RDP_ALPHA 0 /* weight of eps_s^2 (shape) */
#define RDP_BETA 1  /* weight of eps_o^2 (orientation) */
#define RDP_GAMMA 2 /* weight of eps_ee^2 (end-effector position) */
#define RDP_K 3     /* soft-minimum sharpness of the reference loss, 1/m */
#define RDP_P 4     /* soft-minimum power of the exact loss */
#define RDP_HEADER 5

/* ---- L-BFGS parameters (ocra_lbfgs, ocra_sweep): ip[LIP_SIZE], dp[LDP_SIZE] */
#define LIP_MAX_ITER 0
#define LIP_HISTORY 1
#define LIP_CHECK_EVERY 2
#define LIP_N_RESTARTS 3
#define LIP_SIZE 4
#define LIP_PRED_ONLY 4 /* ocra_sweep only: one more int after the LIP_SIZE */
#define LDP_C1 0
#define LDP_BACKTRACK 1
#define LDP_FTOL_REL 2
#define LDP_FTOL_ABS 3
#define LDP_GTOL 4
#define LDP_INITIAL_STEP 5
#define LDP_RESTART_PROGRESS 6
#define LDP_SIZE 7

/* ---- the live warm step (ocra_warm_step): lim = lo[dof], hi[dof]; out[WARM_SIZE] */
#define WARM_F 0          /* loss at the solver's solution */
#define WARM_LOSS 1       /* loss at that solution clipped into the limits (the one returned) */
#define WARM_TERMS 2      /* its terms, TERMS_SIZE doubles (TERM_*) */
#define WARM_PREV_LOSS (WARM_TERMS + TERMS_SIZE) /* loss at q_prev (NaN where none was given) */
#define WARM_PREV_TERMS (WARM_PREV_LOSS + 1)     /* its terms, TERMS_SIZE doubles */
#define WARM_SIZE (WARM_PREV_TERMS + TERMS_SIZE)

/* ---- the branch choice's weights (ocra_viterbi): w[VIT_SIZE] */
#define VIT_W_SPEED 0     /* per mean squared (speed / limit) */
#define VIT_W_VIOLATION 1 /* per unit of (speed / limit - 1) of the fastest joint */
#define VIT_W_TIME 2      /* retime: per second of added time */
#define VIT_SIZE 3

/* ocra_layout fills this many ints: TGT_SIZE, TGT_SHOULDER, TGT_ELBOW, TGT_HAND, TGT_QUAT,
   TERMS_SIZE, RIP_HEADER, RDP_HEADER, LIP_SIZE, LDP_SIZE, WARM_SIZE, VIT_SIZE (the Python mirror
   compares them at load) */
#define LAYOUT_SIZE 12

typedef struct {
    int nf, nth, dof, m, identity, has_cee, reference;
    int kind[MAXF], ti[MAXF], chain[MAXM], bounded[MAXD];
    int njoint, jframe[MAXD], jkind[MAXD];
    int below[MAXD][MAXM];
    double alpha, beta, gamma, k, p;
    double G[MAXF][9], pt[MAXF][3], CeeT[9];
    double A[MAXD][MAXD], b[MAXD], c[MAXD], r[MAXD];
} Robot;

/* eval_lanes.h instantiated for these widths (eval.c): LANES configurations q (LANES x dof)
   against targets (LANES x TGT_SIZE, stride ts: 0 repeats one) -> f (LANES), g (LANES x dof),
   terms (LANES x TERMS_SIZE) or NULL */
void eval_lanes16(const Robot* R, const double* q, const double* tgt, int ts, double* f, double* g, double* terms);
void eval_lanes8(const Robot* R, const double* q, const double* tgt, int ts, double* f, double* g, double* terms);
void eval_lanes1(const Robot* R, const double* q, const double* tgt, int ts, double* f, double* g, double* terms);

/* the batch width of ocra_eval and of the pool's shares */
#define BLOCK 16
/* Fewer configurations than this go one by one through eval_lanes1; from here on through a
   block of 8 (up to 8) or BLOCK, padded with the last one: a block of 8 costs about three
   single evaluations (measured, rx200 and panda). */
#define SMALL_BATCH 4

OCRA_API void ocra_eval(const Robot* R, int N, const double* q, const double* tgt, int tgt_stride, double* f, double* g,
                        double* terms);

#endif
