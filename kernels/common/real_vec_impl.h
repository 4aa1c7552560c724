// Vector helpers in the current precision (see real.h). No #pragma once: included per precision.
inline rfloat RS(rdot)(rfloat3 a, rfloat3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
inline rfloat3 RS(rcross)(rfloat3 a, rfloat3 b) { return (rfloat3)(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x); }
inline rfloat RS(rlen)(rfloat3 a) { return r_sqrt(RS(rdot)(a, a)); }
inline rfloat RS(rmax_abs)(rfloat3 a) { return r_max(r_abs(a.x), r_max(r_abs(a.y), r_abs(a.z))); }
inline rfloat3 RS(rnormalize)(rfloat3 a) { return a * (RL(1.0) / r_sqrt(RS(rdot)(a, a))); }
inline rfloat RS(rclamp)(rfloat x, rfloat lo, rfloat hi) { return r_min(r_max(x, lo), hi); }
inline rfloat3 RS(r3_from4)(float4 a) { return (rfloat3)((rfloat)a.x, (rfloat)a.y, (rfloat)a.z); }
inline rfloat3 RS(r3_from3)(float3 a) { return (rfloat3)((rfloat)a.x, (rfloat)a.y, (rfloat)a.z); }
inline float3 RS(r3_to_f3)(rfloat3 a) { return (float3)((float)a.x, (float)a.y, (float)a.z); }
