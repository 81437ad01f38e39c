/* The robot and loss as data: ocra_init fills a Robot from the arrays of ocra.h, so one
   library serves every robot and loss. */
#include <string.h>

#include "ocra.h"

OCRA_API int ocra_robot_size(void) { return (int)sizeof(Robot); }

/* The layout constants of ocra.h, for the Python mirror to check (LAYOUT_SIZE ints). */
OCRA_API void ocra_layout(int* out) {
    const int v[LAYOUT_SIZE] = {TGT_SIZE, TGT_SHOULDER, TGT_ELBOW, TGT_HAND, TGT_QUAT, TERMS_SIZE,
                                RIP_HEADER, RDP_HEADER, LIP_SIZE, LDP_SIZE, WARM_SIZE, VIT_SIZE};
    memcpy(out, v, sizeof(v));
}

/* ip, dp: see ocra.h. Returns 0, or -1 (a size over the limits) or -2 (the joint
   frames do not match nth). */
OCRA_API int ocra_init(Robot* R, const int* ip, const double* dp) {
    int i, j, o = RIP_HEADER;
    memset(R, 0, sizeof(Robot));
    R->nf = ip[RIP_NF]; R->nth = ip[RIP_NTH]; R->dof = ip[RIP_DOF]; R->m = ip[RIP_M];
    R->identity = ip[RIP_IDENTITY]; R->has_cee = ip[RIP_HAS_CEE]; R->reference = ip[RIP_REFERENCE];
    if (R->nf > MAXF || R->nth > MAXD || R->dof > MAXD || R->m > MAXM || R->m < 2) return -1;
    for (i = 0; i < R->nf; i++) R->kind[i] = ip[o++];
    for (i = 0; i < R->nf; i++) R->ti[i] = ip[o++];
    for (i = 0; i < R->m; i++) R->chain[i] = ip[o++];
    for (i = 0; i < R->dof; i++) R->bounded[i] = ip[o++];
    R->alpha = dp[RDP_ALPHA]; R->beta = dp[RDP_BETA]; R->gamma = dp[RDP_GAMMA]; R->k = dp[RDP_K]; R->p = dp[RDP_P];
    o = RDP_HEADER;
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
