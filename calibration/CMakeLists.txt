# Calibration (calibration.md): parameter groups with exact IFT derivatives, the robust fit
# (Ceres), the report, and the D-optimal experiment design.
find_package(Ceres REQUIRED)
add_library(cathplan_calibration parameters.cc calibrate.cc design.cc)
add_library(cathplan::calibration ALIAS cathplan_calibration)
cathplan_target(cathplan_calibration)
target_link_libraries(cathplan_calibration PUBLIC cathplan::kkt PRIVATE Ceres::ceres)
