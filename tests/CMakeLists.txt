# Tests mirror the source folders. Each test file is its own executable, registered with
# CTest by gtest_discover_tests so that failures name the test.
include(GoogleTest)

add_library(cathplan_test_fixtures INTERFACE)
target_include_directories(cathplan_test_fixtures INTERFACE ${PROJECT_SOURCE_DIR})
# The planner's set-ups of our own (tests/planner/setups/setups.h).
target_compile_definitions(cathplan_test_fixtures INTERFACE
  CATHPLAN_PLANNER_SETUPS_DIR="${CMAKE_CURRENT_SOURCE_DIR}/planner/setups")
# Tests that read the repository's own files (models/chamber.obj) find them here.
target_compile_definitions(cathplan_test_fixtures INTERFACE CATHPLAN_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

function(cathplan_test name)
  cmake_parse_arguments(T "" "" "SOURCES;LIBS" ${ARGN})
  add_executable(${name} ${T_SOURCES})
  cathplan_target(${name})
  target_link_libraries(${name} PRIVATE ${T_LIBS} cathplan_test_fixtures GTest::gtest_main)
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 120)
endfunction()

file(GLOB_RECURSE _tests CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*_test.cc)
foreach(src ${_tests})
  get_filename_component(_name ${src} NAME_WE)
  cathplan_test(${_name} SOURCES ${src} LIBS cathplan::planner cathplan::tracking)
endforeach()

# The command line, end to end: exit codes and messages (tests/cli/cli_test.sh).
add_test(NAME cli_test COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/cli/cli_test.sh $<TARGET_FILE:cathplan>)
set_tests_properties(cli_test PROPERTIES TIMEOUT 300)
