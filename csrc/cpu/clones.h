// Function attributes of the CPU stages' hot loops: compiled once per
// instruction set and picked at load time, and kept whole for the vectoriser.
#pragma once

// Hot loops are compiled twice on x86-64 Linux with GCC, for x86-64-v3 machines
// (AVX2 and FMA; AVX2 alone before GCC 12) and for the baseline; the loader
// picks one at start-up, so a portable wheel still runs at AVX2 speed. Where a
// file lets the compiler fuse multiply-adds (the blending passes), only the v3
// clone does, so the clones differ in the last bits. (An AVX-512 clone of the
// tile kernels, one vector per tile row, was no faster.)
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__linux__)
#if __GNUC__ >= 12  // dispatch on the x86-64 ISA levels
#define GS3LAM_CLONED __attribute__((target_clones("arch=x86-64-v3", "default")))
#else
#define GS3LAM_CLONED __attribute__((target_clones("avx2", "default")))
#endif
#else
#define GS3LAM_CLONED
#endif

// Helpers of the cloned functions: inlined into each clone, so they are
// compiled for its instruction set (a call would run the baseline code).
// GS3LAM_FLATTEN inlines everything a cloned function calls, so that a loop
// over whole per-element functions can vectorise.
#if defined(__GNUC__) || defined(__clang__)
#define GS3LAM_INLINE inline __attribute__((always_inline))
#define GS3LAM_FLATTEN __attribute__((flatten))
#else
#define GS3LAM_INLINE inline
#define GS3LAM_FLATTEN
#endif
