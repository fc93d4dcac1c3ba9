// Index of the lowest set bit, for the loops that visit the set bits of a mask.
#pragma once

#include <cstdint>

namespace gs3lam::cpu {

// m must not be 0.
inline int lowest_bit(uint64_t m) {
#if defined(__GNUC__) || defined(__clang__)
  return __builtin_ctzll(m);
#else
  int i = 0;
  while (!((m >> i) & 1u)) ++i;
  return i;
#endif
}

}  // namespace gs3lam::cpu
