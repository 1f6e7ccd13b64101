# Google Benchmark programs (cathplan_bench_equilibrium, cathplan_bench_planner,
# cathplan_bench_mesh). Run with --benchmark_repetitions=5 for medians, e.g.
#   build/benchmarks/cathplan_bench_equilibrium --benchmark_repetitions=5 \
#       --benchmark_report_aggregates_only=true
# (The harness of `cathplan bench` is benchmarks/harness/, built with the command line.)
add_executable(cathplan_bench_equilibrium equilibrium_bench.cc)
cathplan_target(cathplan_bench_equilibrium)
target_link_libraries(cathplan_bench_equilibrium PRIVATE cathplan::kkt benchmark::benchmark)

add_executable(cathplan_bench_planner planner_bench.cc)
cathplan_target(cathplan_bench_planner)
target_link_libraries(cathplan_bench_planner PRIVATE cathplan::planner benchmark::benchmark)
# BM_PlanStep plans on the test set-ups (tests/planner/setups/setups.h).
target_include_directories(cathplan_bench_planner PRIVATE ${PROJECT_SOURCE_DIR})
target_compile_definitions(cathplan_bench_planner PRIVATE
  CATHPLAN_PLANNER_SETUPS_DIR="${PROJECT_SOURCE_DIR}/tests/planner/setups")

# The mesh surface: construction, evaluation, an equilibrium on the bundled chamber.
add_executable(cathplan_bench_mesh mesh_bench.cc)
cathplan_target(cathplan_bench_mesh)
target_link_libraries(cathplan_bench_mesh PRIVATE cathplan::kkt benchmark::benchmark)

# Calibration: a fit at n = 9 from 50 observations; the IFT derivatives' cost.
add_executable(cathplan_bench_calibration calibration_bench.cc)
cathplan_target(cathplan_bench_calibration)
target_link_libraries(cathplan_bench_calibration PRIVATE cathplan::calibration benchmark::benchmark)
# Friction: a stuck and a sliding step of the sequence solver against one warm re-solve.
add_executable(cathplan_bench_friction friction_bench.cc)
cathplan_target(cathplan_bench_friction)
target_link_libraries(cathplan_bench_friction PRIVATE cathplan::planner benchmark::benchmark)
# Its set-ups on the contact layer's surfaces (tests/contact_fixtures.h, which need gtest).
if(TARGET GTest::gtest)
  target_link_libraries(cathplan_bench_friction PRIVATE GTest::gtest)
  target_include_directories(cathplan_bench_friction PRIVATE ${PROJECT_SOURCE_DIR})
  target_compile_definitions(cathplan_bench_friction PRIVATE CATHPLAN_BENCH_FIXTURES)
endif()

# Closed-loop tracking: a control step against a planner step, the receding-horizon solve.
add_executable(cathplan_bench_tracking tracking_bench.cc)
cathplan_target(cathplan_bench_tracking)
target_link_libraries(cathplan_bench_tracking PRIVATE cathplan::tracking benchmark::benchmark)
