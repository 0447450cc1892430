cmake_minimum_required(VERSION 3.18)
project(regnet_kernels LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)

find_package(Python COMPONENTS Interpreter Development.Module REQUIRED)
find_package(pybind11 CONFIG REQUIRED)

# Eigen comes from the PyPI package cmeel-eigen (a build requirement); its CMake
# config lives under <site-packages>/cmeel.prefix.
execute_process(
  COMMAND "${Python_EXECUTABLE}" -c "import cmeel, os; print(os.path.join(os.path.dirname(os.path.dirname(cmeel.__file__)), 'cmeel.prefix'))"
  OUTPUT_VARIABLE REGNET_CMEEL_PREFIX OUTPUT_STRIP_TRAILING_WHITESPACE ERROR_QUIET)
list(APPEND CMAKE_PREFIX_PATH "${REGNET_CMEEL_PREFIX}")
find_package(Eigen3 3.3 CONFIG REQUIRED)

file(GLOB REGNET_SOURCES CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/csrc/*.cpp")
file(GLOB REGNET_HEADERS CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/csrc/*.h")

# A fingerprint of the kernel sources, compiled into the module, so that
# `import regnet` can tell a stale build from the source tree it runs with.
set(REGNET_SRC_CONCAT "")
set(REGNET_ALL_SOURCES ${REGNET_SOURCES} ${REGNET_HEADERS})
list(SORT REGNET_ALL_SOURCES)
foreach(f ${REGNET_ALL_SOURCES})
  file(SHA256 "${f}" h)
  get_filename_component(n "${f}" NAME)
  string(APPEND REGNET_SRC_CONCAT "${n}:${h}\n")
endforeach()
string(SHA256 REGNET_SOURCE_HASH "${REGNET_SRC_CONCAT}")

pybind11_add_module(_C MODULE ${REGNET_SOURCES})
target_link_libraries(_C PRIVATE Eigen3::Eigen)
target_compile_definitions(_C PRIVATE REGNET_SOURCE_HASH="${REGNET_SOURCE_HASH}")
# -O3, no -march=native. REGNET_SIMD picks how the hot loops use SIMD:
#   baseline (default): plain x86-64 (SSE2) code; measured as fast as the others (README)
#   dispatch: target_clones for AVX-512 / AVX2 / baseline, chosen at load time
#   avx2: the whole module built with -mavx2 -mfma
# -ffp-contract=off keeps a*b+c unfused so the kernels' squared distances are
# bit-identical to the pure-torch references (and independent of the SIMD level).
set(REGNET_SIMD "baseline" CACHE STRING "baseline | dispatch | avx2")
target_compile_options(_C PRIVATE -O3 -ffp-contract=off -fno-math-errno -Wall -Wextra)
if(REGNET_SIMD STREQUAL "dispatch")
  target_compile_definitions(_C PRIVATE REGNET_RUNTIME_DISPATCH=1)
elseif(REGNET_SIMD STREQUAL "avx2")
  target_compile_options(_C PRIVATE -mavx2 -mfma)
elseif(NOT REGNET_SIMD STREQUAL "baseline")
  message(FATAL_ERROR "REGNET_SIMD must be dispatch, baseline or avx2, got ${REGNET_SIMD}")
endif()
find_package(Threads REQUIRED)
target_link_libraries(_C PRIVATE Threads::Threads)

install(TARGETS _C LIBRARY DESTINATION regnet)
