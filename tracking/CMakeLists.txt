# Closed-loop tracking (issue #13): the controller, the simulated plant, the experiment.
add_library(cathplan_tracking controller.cc nominal_settle.cc plant.cc settle.cc track.cc)
add_library(cathplan::tracking ALIAS cathplan_tracking)
cathplan_target(cathplan_tracking)
target_link_libraries(cathplan_tracking PUBLIC cathplan::planner)
