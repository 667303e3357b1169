# ltnet: native CPU kernels for LTNet's cost-volume operators, built as the Python module ltnet._C.
cmake_minimum_required(VERSION 3.25)
project(ltnet LANGUAGES CXX)

# torch >= 2.13's headers need C++20 (whichever older stable ABI they are told to target).
set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

option(LTNET_NATIVE_ARCH "Compile for this machine's CPU (-march=native); turn off for portable wheels" ON)
option(LTNET_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)

find_package(Python REQUIRED COMPONENTS Interpreter Development.Module)

# Torch's paths come from the torch in the build environment. find_package(Torch) is avoided on
# purpose: with a CUDA build of torch and no CUDA toolkit it stops ("cannot find the CUDA libraries"),
# and these kernels need only the CPU library. The oldest torch the build must load into comes from
# build_support/torch_requirement.py (MINIMUM_TORCH, also the wheel's torch>= requirement).
execute_process(
  COMMAND "${Python_EXECUTABLE}" -c
    "import sys; sys.path.insert(0, sys.argv[1]); import torch_requirement as r, torch, torch.utils.cpp_extension as e; print(','.join(e.include_paths())); print(','.join(e.library_paths())); print(torch.__version__); print(r.MINIMUM_TORCH); print(r.target_version_hex()); print(int(r.satisfies(torch.__version__)))"
    "${CMAKE_CURRENT_SOURCE_DIR}/build_support"
  OUTPUT_VARIABLE TORCH_INFO
  RESULT_VARIABLE TORCH_INFO_RESULT
  OUTPUT_STRIP_TRAILING_WHITESPACE)
if(NOT TORCH_INFO_RESULT EQUAL 0)
  message(FATAL_ERROR "ltnet: could not import torch with ${Python_EXECUTABLE}. Install torch first "
                      "(pip install 'torch>=2.10'; make install takes torch==2.13.0) or build with build isolation.")
endif()
string(REPLACE "\n" ";" TORCH_INFO "${TORCH_INFO}")
list(GET TORCH_INFO 0 TORCH_INCLUDE_DIRS)
list(GET TORCH_INFO 1 TORCH_LIBRARY_DIRS)
list(GET TORCH_INFO 2 TORCH_VERSION)
list(GET TORCH_INFO 3 LTNET_TORCH_MINIMUM)
list(GET TORCH_INFO 4 LTNET_TORCH_TARGET_VERSION)
list(GET TORCH_INFO 5 TORCH_NEW_ENOUGH)
string(REPLACE "," ";" TORCH_INCLUDE_DIRS "${TORCH_INCLUDE_DIRS}")
string(REPLACE "," ";" TORCH_LIBRARY_DIRS "${TORCH_LIBRARY_DIRS}")
if(NOT TORCH_NEW_ENOUGH)
  message(FATAL_ERROR "ltnet: torch ${TORCH_VERSION} is older than ${LTNET_TORCH_MINIMUM}, the oldest release whose "
                      "stable ABI has what the kernels use. Install torch>=${LTNET_TORCH_MINIMUM}.")
endif()
message(STATUS "ltnet: building against torch ${TORCH_VERSION}, stable ABI of torch ${LTNET_TORCH_MINIMUM} "
               "(TORCH_TARGET_VERSION=${LTNET_TORCH_TARGET_VERSION})")

# The stable C API (aoti_torch_*, torch_* functions) lives in libtorch_cpu; nothing of c10 is linked.
find_library(TORCH_CPU_LIBRARY torch_cpu PATHS ${TORCH_LIBRARY_DIRS} NO_DEFAULT_PATH REQUIRED)

# One file per operator family, one registration file.
Python_add_library(_C MODULE WITH_SOABI
  csrc/register.cpp
  csrc/correlation_volumes.cpp
  csrc/geometry_target_volume.cpp
  csrc/topk_soft_argmin.cpp
  csrc/forward_warp.cpp
)
target_include_directories(_C SYSTEM PRIVATE ${TORCH_INCLUDE_DIRS})
# TORCH_TARGET_VERSION: the stable headers offer only what that torch release has, and torch's
# non-stable headers (ATen, c10) refuse to compile. No _GLIBCXX_USE_CXX11_ABI: only C types
# (handles, integers, function pointers) cross into libtorch, so the library no longer has to
# match the std::string layout torch was compiled with.
target_compile_definitions(_C PRIVATE TORCH_TARGET_VERSION=${LTNET_TORCH_TARGET_VERSION})
# No -fopenmp: torch::stable::parallel_for runs the tasks on torch's own thread pool, inside
# libtorch, so this library neither compiles OpenMP regions nor links an OpenMP runtime.
target_compile_options(_C PRIVATE -O3 -Wall -Wextra -Wno-unused-parameter)
if(LTNET_NATIVE_ARCH)
  # No instruction set is assumed: the compiler targets the build machine, x86 or ARM. GCC and
  # Clang take -march=native on x86 and on Linux aarch64; -mcpu=native is ARM's own spelling (and
  # what older Apple Clang accepts); a compiler that takes neither builds for its default target.
  include(CheckCXXCompilerFlag)
  check_cxx_compiler_flag(-march=native LTNET_HAS_MARCH_NATIVE)
  if(LTNET_HAS_MARCH_NATIVE)
    target_compile_options(_C PRIVATE -march=native)
  else()
    check_cxx_compiler_flag(-mcpu=native LTNET_HAS_MCPU_NATIVE)
    if(LTNET_HAS_MCPU_NATIVE)
      target_compile_options(_C PRIVATE -mcpu=native)
    else()
      message(STATUS "ltnet: the compiler takes neither -march=native nor -mcpu=native; building for its default target")
    endif()
  endif()
endif()
if(LTNET_SANITIZE)
  # float-cast-overflow is not part of "undefined" in GCC; it checks the warp's float -> column casts.
  # (No float-divide-by-zero: 1 / C = inf for C = 0 is intended.) Run with tools/asan.sh.
  target_compile_options(_C PRIVATE -fsanitize=address,undefined,float-cast-overflow -fno-omit-frame-pointer -O1)
  target_link_options(_C PRIVATE -fsanitize=address,undefined,float-cast-overflow)
endif()
target_link_libraries(_C PRIVATE ${TORCH_CPU_LIBRARY})
# Hidden by default (torch's stable headers are, too): the library exports PyInit__C only.
# The installed module finds libtorch_cpu next to it in site-packages (torch is imported first
# anyway, and then the loaded one is used); the build tree's copy uses the build's torch.
set_target_properties(_C PROPERTIES
  CXX_VISIBILITY_PRESET hidden
  VISIBILITY_INLINES_HIDDEN ON
  BUILD_RPATH "${TORCH_LIBRARY_DIRS}"
  INSTALL_RPATH "$ORIGIN/../torch/lib")

# import ltnet compares the running torch with TORCH_MINIMUM; TORCH_VERSION says what built it.
file(WRITE "${CMAKE_CURRENT_BINARY_DIR}/_build_info.py"
  "# Written by CMake at build time.\nTORCH_VERSION = \"${TORCH_VERSION}\"\nTORCH_MINIMUM = \"${LTNET_TORCH_MINIMUM}\"\nNATIVE_ARCH = \"${LTNET_NATIVE_ARCH}\"\nSANITIZE = \"${LTNET_SANITIZE}\"\n")
install(TARGETS _C LIBRARY DESTINATION ltnet)
install(FILES "${CMAKE_CURRENT_BINARY_DIR}/_build_info.py" DESTINATION ltnet)
