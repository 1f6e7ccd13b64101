# Algorithm 1 and the actuation update of eq. (12).
add_library(cathplan_planner planner.cc plan_output.cc gnuplot.cc replay.cc stabilize.cc)
add_library(cathplan::planner ALIAS cathplan_planner)
cathplan_target(cathplan_planner)
target_link_libraries(cathplan_planner PUBLIC cathplan::kkt)
