cmake_minimum_required(VERSION 3.22)
project(cathplan VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

option(CATHPLAN_BUILD_TESTS "Build the tests" ON)
option(CATHPLAN_BUILD_BENCHMARKS "Build the Google Benchmark programs" ON)

# Warnings for the project's own code only (not for generated protobuf code).
set(CATHPLAN_WARNINGS -Wall -Wextra -Wshadow -Wnon-virtual-dtor)

find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(PkgConfig REQUIRED)
pkg_check_modules(IPOPT REQUIRED IMPORTED_TARGET ipopt)
find_package(NLopt REQUIRED)
find_package(Protobuf REQUIRED)
find_package(gRPC CONFIG REQUIRED)
find_package(CLI11 CONFIG REQUIRED)

# SuiteSparse ships no CMake config on Debian 12: one INTERFACE IMPORTED target.
find_path(SUITESPARSE_INCLUDE_DIR cholmod.h PATH_SUFFIXES suitesparse REQUIRED)
set(_ss_libs "")
foreach(lib cholmod umfpack amd colamd camd ccolamd suitesparseconfig)
  find_library(SUITESPARSE_${lib}_LIBRARY ${lib} REQUIRED)
  list(APPEND _ss_libs ${SUITESPARSE_${lib}_LIBRARY})
endforeach()
add_library(SuiteSparse::SuiteSparse INTERFACE IMPORTED)
set_target_properties(SuiteSparse::SuiteSparse PROPERTIES
  INTERFACE_INCLUDE_DIRECTORIES "${SUITESPARSE_INCLUDE_DIR}"
  INTERFACE_LINK_LIBRARIES "${_ss_libs}")

# Every target includes from the source root ("model/model.h") and the generated proto
# headers ("cathplan/v1/cathplan.pb.h").
function(cathplan_target target)
  target_include_directories(${target} PUBLIC ${PROJECT_SOURCE_DIR})
  target_compile_options(${target} PRIVATE ${CATHPLAN_WARNINGS})
endfunction()

if(CATHPLAN_BUILD_TESTS)
  enable_testing()
  find_package(GTest REQUIRED)
endif()

add_subdirectory(proto)
add_subdirectory(model)
add_subdirectory(solver)
add_subdirectory(kkt)
add_subdirectory(planner)
add_subdirectory(tracking)
foreach(part server clients)
  if(EXISTS ${PROJECT_SOURCE_DIR}/${part}/CMakeLists.txt)
    add_subdirectory(${part})
  endif()
endforeach()
add_subdirectory(benchmarks/harness)
add_subdirectory(cli)

if(CATHPLAN_BUILD_TESTS)
  add_subdirectory(tests)
endif()
if(CATHPLAN_BUILD_BENCHMARKS)
  find_package(benchmark REQUIRED)
  add_subdirectory(benchmarks)
endif()
