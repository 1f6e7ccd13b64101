# The benchmarking harness behind `cathplan bench` (harness.h): every backend on a suite of
# problem files, with a scipy SLSQP baseline, tables, JSON, CSV and gnuplot plots. Its
# results are the messages of bench.proto. Built always (the command line links it); the
# Google Benchmark programs beside it only with CATHPLAN_BUILD_BENCHMARKS.
add_library(cathplan_bench_harness harness.cc bench.proto)
add_library(cathplan::bench_harness ALIAS cathplan_bench_harness)
cathplan_target(cathplan_bench_harness)
target_include_directories(cathplan_bench_harness PUBLIC ${CMAKE_CURRENT_BINARY_DIR}/gen
  PRIVATE ${CMAKE_CURRENT_BINARY_DIR}/gen/benchmarks/harness)
target_link_libraries(cathplan_bench_harness PUBLIC cathplan::planner CLI11::CLI11)
# Generated as gen/benchmarks/harness/bench.pb.h: included as "benchmarks/harness/bench.pb.h".
file(MAKE_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR}/gen/benchmarks/harness)
protobuf_generate(TARGET cathplan_bench_harness LANGUAGE cpp
  IMPORT_DIRS ${CMAKE_CURRENT_SOURCE_DIR} PROTOC_OUT_DIR ${CMAKE_CURRENT_BINARY_DIR}/gen/benchmarks/harness)
target_compile_definitions(cathplan_bench_harness PRIVATE
  CATHPLAN_BENCH_SUITE_DIR="${PROJECT_SOURCE_DIR}/benchmarks/suite"
  CATHPLAN_BENCH_SCIPY_SCRIPT="${PROJECT_SOURCE_DIR}/benchmarks/scipy_baseline.py")

# The harness on its own, with the flags of `cathplan bench`:
#   build/benchmarks/harness/cathplan_bench_suite --out results.json --csv results.csv --plot bench.svg
add_executable(cathplan_bench_suite bench_main.cc)
cathplan_target(cathplan_bench_suite)
target_link_libraries(cathplan_bench_suite PRIVATE cathplan::bench_harness)

# Which of NLopt's stopping settings reach the harness's tolerance (README, RESULTS.md):
#   build/benchmarks/harness/cathplan_nlopt_study
add_executable(cathplan_nlopt_study nlopt_study.cc)
cathplan_target(cathplan_nlopt_study)
target_link_libraries(cathplan_nlopt_study PRIVATE cathplan::bench_harness)

if(CATHPLAN_BUILD_TESTS)
  include(GoogleTest)
  add_executable(harness_test harness_test.cc)
  cathplan_target(harness_test)
  target_link_libraries(harness_test PRIVATE cathplan::bench_harness GTest::gtest_main)
  gtest_discover_tests(harness_test DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 120)
endif()
