# KKT systems of eq. (8): the quasistatic Jacobian (eq. 10 with the contact), the Newton
# solver, and the solver dispatch. SuiteSparse stays private.
add_library(cathplan_kkt solve.cc kkt_system.cc newton.cc jacobians.cc sequence.cc friction_jacobian.cc)
add_library(cathplan::kkt ALIAS cathplan_kkt)
cathplan_target(cathplan_kkt)
target_link_libraries(cathplan_kkt PUBLIC cathplan::solver PRIVATE SuiteSparse::SuiteSparse)
