// The manifold walk in the precision the feature set chose: float, or double with WALK_FP64
// (devices with cl_khr_fp64). Code after this header uses RS(...) names in that precision.
#pragma once
#include "scene/scene.h"
#include "geometry/frame.h"
#ifdef WALK_FP64
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
#define REAL_DOUBLE
#include "geometry/diffgeom_impl.h"
#else
#undef REAL_DOUBLE
#endif
#include "manifold/walk_impl.h"
