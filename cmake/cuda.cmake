# Resolves GS3LAM_ENABLE_CUDA and, when CUDA is on, adds the kernels in
# csrc/cuda to the _C module.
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

file(GLOB GS3LAM_CUDA_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/csrc/cuda/*.cu)
if(GS3LAM_WITH_CUDA AND NOT GS3LAM_CUDA_SOURCES)
  # The switch is in place before the kernels are: nothing to build yet.
  message(STATUS "gs3lam: CUDA compiler found but csrc/cuda has no kernels yet; CPU backend only")
  set(GS3LAM_WITH_CUDA OFF)
endif()
message(STATUS "gs3lam: CUDA backend ${GS3LAM_WITH_CUDA} (GS3LAM_ENABLE_CUDA=${GS3LAM_ENABLE_CUDA})")
