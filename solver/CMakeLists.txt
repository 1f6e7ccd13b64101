# Equilibrium of eq. (3) with Ipopt and NLopt; the backends stay private.
add_library(cathplan_solver equilibrium.cc ipopt_solver.cc lifted_nlp.cc nlopt_solver.cc proto_conversions.cc)
add_library(cathplan::solver ALIAS cathplan_solver)
cathplan_target(cathplan_solver)
target_link_libraries(cathplan_solver PUBLIC cathplan::model PRIVATE PkgConfig::IPOPT NLopt::nlopt)
# Ipopt's answer with a surface is finished by Newton's active-set method on its active set
# (solver/backends.h IpoptFinish): solver and kkt depend on each other, a cycle of static
# libraries that CMake repeats on the link line.
target_link_libraries(cathplan_solver PRIVATE cathplan_kkt)
