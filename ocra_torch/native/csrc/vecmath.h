/* Math functions with vector variants: glibc's libmvec provides sin, cos, atan2, exp, log and
   pow for SIMD registers (within 4 ulp of libm); declaring them `simd` lets `#pragma omp simd`
   loops (-fopenmp-simd) call those variants. Built with -DOCRA_NO_MVEC where libmvec cannot be
   linked: the same loops then call scalar libm (same results to rounding, less vectorised). */
#ifndef OCRA_VECMATH_H
#define OCRA_VECMATH_H

#include <math.h>

#ifndef OCRA_NO_MVEC
double sin(double) __attribute__((simd("notinbranch")));
double cos(double) __attribute__((simd("notinbranch")));
double atan2(double, double) __attribute__((simd("notinbranch")));
double exp(double) __attribute__((simd("notinbranch")));
double log(double) __attribute__((simd("notinbranch")));
double pow(double, double) __attribute__((simd("notinbranch")));
#endif

#endif
