// Thin OpenMP helpers, so the stages also build (serially) without OpenMP.
#pragma once

#ifdef _OPENMP
#include <omp.h>
#endif

namespace gs3lam::cpu {

inline int thread_index() {
#ifdef _OPENMP
  return omp_get_thread_num();
#else
  return 0;
#endif
}

inline int max_threads() {
#ifdef _OPENMP
  return omp_get_max_threads();
#else
  return 1;
#endif
}

}  // namespace gs3lam::cpu
