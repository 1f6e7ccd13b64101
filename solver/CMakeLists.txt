# Equilibrium of eq. (3) with Ipopt and NLopt; the backends stay private.
add_library(cathplan_solver equilibrium.cc ipopt_solver.cc lifted_nlp.cc nlopt_solver.cc proto_conversions.cc)
add_library(cathplan::solver ALIAS cathplan_solver)
cathplan_target(cathplan_solver)
target_link_libraries(cathplan_solver PUBLIC cathplan::model PRIVATE PkgConfig::IPOPT NLopt::nlopt)
