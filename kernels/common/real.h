// Precision-generic vocabulary for code that exists in float and, behind WALK_FP64, in double
// (the manifold walk and the differential geometry it needs). Include this header, then a
// generic *_impl.h, once with REAL_DOUBLE undefined and once with it defined: names declared
// with RS(name) get the suffix _f or _d. No #pragma once: it is meant to be re-included.
#undef rfloat
#undef rfloat2
#undef rfloat3
#undef rfloat4
#undef RS
#undef RL
#undef r_sqrt
#undef r_abs
#undef r_min
#undef r_max
#undef r_acos
#undef r_atan2
#undef r_copysign
#undef R_EPS

#ifdef REAL_DOUBLE
#define rfloat double
#define rfloat2 double2
#define rfloat3 double3
#define rfloat4 double4
#define RS(name) name##_d
#define RL(x) ((double)(x))
#define R_EPS 2.220446049250313e-16
#ifdef CAUSTICL_POCL
#define r_sqrt(x) __builtin_sqrt(x)
#define r_abs(x) __builtin_fabs(x)
#define r_min(a, b) __builtin_fmin(a, b)
#define r_max(a, b) __builtin_fmax(a, b)
#define r_copysign(a, b) __builtin_copysign(a, b)
#else
#define r_sqrt(x) sqrt(x)
#define r_abs(x) fabs(x)
#define r_min(a, b) fmin(a, b)
#define r_max(a, b) fmax(a, b)
#define r_copysign(a, b) copysign(a, b)
#endif
#define r_acos(x) acos(x)
#define r_atan2(y, x) atan2(y, x)
#else
#define rfloat float
#define rfloat2 float2
#define rfloat3 float3
#define rfloat4 float4
#define RS(name) name##_f
#define RL(x) ((float)(x))
#define R_EPS 1.1920929e-7f
#define r_sqrt(x) m_sqrt(x)
#define r_abs(x) m_abs(x)
#define r_min(a, b) m_min(a, b)
#define r_max(a, b) m_max(a, b)
#define r_copysign(a, b) m_copysign(a, b)
#define r_acos(x) m_acos(x)
#define r_atan2(y, x) m_atan2(y, x)
#endif
