# Resolves GS3LAM_ENABLE_CUDA and, when CUDA is on, adds the kernels in
# csrc/cuda to the _C module (static CUDA runtime, no torch involved).
set(GS3LAM_WITH_CUDA OFF)
if(NOT GS3LAM_ENABLE_CUDA STREQUAL "OFF")
  include(CheckLanguage)
  check_language(CUDA)
  if(CMAKE_CUDA_COMPILER)
    set(GS3LAM_WITH_CUDA ON)
  elseif(GS3LAM_ENABLE_CUDA STREQUAL "ON")
    message(FATAL_ERROR "GS3LAM_ENABLE_CUDA=ON but no CUDA compiler (nvcc) was found; "
                        "install the CUDA toolkit or build with GS3LAM_ENABLE_CUDA=OFF")
  else()
    message(STATUS "gs3lam: no CUDA compiler found, building the CPU backend only")
  endif()
endif()
message(STATUS "gs3lam: CUDA backend ${GS3LAM_WITH_CUDA} (GS3LAM_ENABLE_CUDA=${GS3LAM_ENABLE_CUDA})")

if(GS3LAM_WITH_CUDA)
  # Turing to Hopper as real code, plus PTX of the newest so later GPUs JIT it.
  # Narrow it for quicker builds: -DCMAKE_CUDA_ARCHITECTURES="86;90".
  if(NOT DEFINED CMAKE_CUDA_ARCHITECTURES OR CMAKE_CUDA_ARCHITECTURES STREQUAL "")
    set(CMAKE_CUDA_ARCHITECTURES "75-real;80-real;86-real;89-real;90")
  endif()
  if(DEFINED ENV{GS3LAM_CUDA_ARCHITECTURES})
    set(CMAKE_CUDA_ARCHITECTURES "$ENV{GS3LAM_CUDA_ARCHITECTURES}")
  endif()
  set(CMAKE_CUDA_RUNTIME_LIBRARY Static)
  enable_language(CUDA)
  set(CMAKE_CUDA_STANDARD 17)
  set(CMAKE_CUDA_STANDARD_REQUIRED ON)
  file(GLOB GS3LAM_CUDA_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/csrc/cuda/*.cu
       ${CMAKE_CURRENT_SOURCE_DIR}/csrc/cuda/*.cpp)
  target_sources(_C PRIVATE ${GS3LAM_CUDA_SOURCES})
  # Reported by gs3lam._C.cuda_architectures(); commas, as a ';' would split the define.
  string(REPLACE ";" "," GS3LAM_ARCH_STRING "${CMAKE_CUDA_ARCHITECTURES}")
  target_compile_definitions(_C PRIVATE GS3LAM_WITH_CUDA
                             GS3LAM_CUDA_ARCHITECTURES="${GS3LAM_ARCH_STRING}")
  set_target_properties(_C PROPERTIES CUDA_ARCHITECTURES "${CMAKE_CUDA_ARCHITECTURES}")
  find_package(CUDAToolkit REQUIRED)
  target_link_libraries(_C PRIVATE CUDA::cudart_static)
  target_compile_options(_C PRIVATE $<$<COMPILE_LANGUAGE:CUDA>:--expt-relaxed-constexpr -lineinfo>)
endif()
