# The `cathplan` command line.
add_executable(cathplan main.cc cli_common.cc calibrate_cmd.cc replay_command.cc track_command.cc stabilize_command.cc)
cathplan_target(cathplan)
target_link_libraries(cathplan PRIVATE cathplan::planner cathplan::tracking cathplan::bench_harness cathplan::server cathplan::calibration CLI11::CLI11)
