cmake_minimum_required(VERSION 3.18)
project(gs3lam LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

# CUDA switch: AUTO builds the CUDA backend when nvcc is found, ON requires it,
# OFF never builds it. The environment variable of the same name is used when
# the CMake option is left at AUTO.
set(GS3LAM_ENABLE_CUDA "AUTO" CACHE STRING "Build the CUDA backend: AUTO, ON or OFF")
if(DEFINED ENV{GS3LAM_ENABLE_CUDA} AND GS3LAM_ENABLE_CUDA STREQUAL "AUTO")
  set(GS3LAM_ENABLE_CUDA "$ENV{GS3LAM_ENABLE_CUDA}")
endif()
string(TOUPPER "${GS3LAM_ENABLE_CUDA}" GS3LAM_ENABLE_CUDA)
if(NOT GS3LAM_ENABLE_CUDA MATCHES "^(AUTO|ON|OFF)$")
  message(FATAL_ERROR "GS3LAM_ENABLE_CUDA must be AUTO, ON or OFF, not '${GS3LAM_ENABLE_CUDA}'")
endif()

find_package(Python 3.9 REQUIRED COMPONENTS Interpreter Development.Module)
find_package(pybind11 CONFIG REQUIRED)
find_package(OpenMP COMPONENTS CXX)

file(GLOB GS3LAM_CPU_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/csrc/cpu/*.cpp)
pybind11_add_module(_C MODULE csrc/bindings.cpp ${GS3LAM_CPU_SOURCES})
target_include_directories(_C PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/csrc)
if(OpenMP_CXX_FOUND)
  target_link_libraries(_C PRIVATE OpenMP::OpenMP_CXX)
else()
  message(WARNING "OpenMP not found: the CPU rasterizer will run on one thread")
endif()
if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(
    _C PRIVATE $<$<COMPILE_LANGUAGE:CXX>:-O3 -fno-trapping-math -fno-math-errno -ffp-contract=off -Wall -Wextra
               -Wno-unused-parameter>)
  # The blending passes may fuse multiply-adds: the x86-64-v3 clones of their tile kernels
  # then use FMA (backward about 10 %, forward 5 % faster). Elsewhere, and in the baseline
  # clones, every product is rounded on its own, as in the reference.
  set_source_files_properties(csrc/cpu/blend.cpp csrc/cpu/blend_backward.cpp
                              PROPERTIES COMPILE_OPTIONS -ffp-contract=fast)
endif()

include(cmake/cuda.cmake)

install(TARGETS _C LIBRARY DESTINATION gs3lam)
