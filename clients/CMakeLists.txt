# Clients of cathplan.v1.CatheterPlanner: a C++ library with an example program, and a
# Python package for Debian's /usr/bin/python3 whose stubs this build generates.

# grpc.health.v1 (from Debian's grpc-proto): the C++ client's Health() and the tests.
find_path(CATHPLAN_GRPC_PROTO_DIR grpc/health/v1/health.proto PATHS /usr/share/grpc-proto
  DOC "the standard gRPC .proto files (Debian package grpc-proto)")
if(NOT CATHPLAN_GRPC_PROTO_DIR)
  message(FATAL_ERROR "grpc/health/v1/health.proto not found: install Debian's grpc-proto (scripts/setup.sh)")
endif()
set(_health_out ${CMAKE_CURRENT_BINARY_DIR}/grpc/health/v1)
set(_health_cpp ${_health_out}/health.pb.h ${_health_out}/health.pb.cc
  ${_health_out}/health.grpc.pb.h ${_health_out}/health.grpc.pb.cc)
add_custom_command(OUTPUT ${_health_cpp}
  COMMAND $<TARGET_FILE:protobuf::protoc> --cpp_out=${CMAKE_CURRENT_BINARY_DIR}
    --grpc_out=${CMAKE_CURRENT_BINARY_DIR} --plugin=protoc-gen-grpc=$<TARGET_FILE:gRPC::grpc_cpp_plugin>
    -I ${CATHPLAN_GRPC_PROTO_DIR} ${CATHPLAN_GRPC_PROTO_DIR}/grpc/health/v1/health.proto
  DEPENDS ${CATHPLAN_GRPC_PROTO_DIR}/grpc/health/v1/health.proto
  COMMENT "Generating the C++ stubs of grpc.health.v1")
add_library(cathplan_grpc_health ${_health_cpp})
target_link_libraries(cathplan_grpc_health PUBLIC protobuf::libprotobuf gRPC::grpc++)
target_include_directories(cathplan_grpc_health PUBLIC ${CMAKE_CURRENT_BINARY_DIR})

add_library(cathplan_client cpp/client.cc cpp/track_session.cc)
add_library(cathplan::client ALIAS cathplan_client)
cathplan_target(cathplan_client)
target_link_libraries(cathplan_client PUBLIC cathplan::proto gRPC::grpc++ PRIVATE cathplan_grpc_health)

add_executable(cathplan_client_example cpp/example.cc)
cathplan_target(cathplan_client_example)
target_link_libraries(cathplan_client_example PRIVATE cathplan::client cathplan::model CLI11::CLI11)

# Python: stubs generated with the system protoc and grpc_python_plugin, next to a copy of
# the package, in build/clients/python (PYTHONPATH=build/clients/python). The standard
# protos are copied under grpc_std/ first: a generated `grpc` package would hide grpcio.
find_program(CATHPLAN_GRPC_PYTHON_PLUGIN grpc_python_plugin)
if(CATHPLAN_GRPC_PYTHON_PLUGIN)
  set(_py ${CMAKE_CURRENT_BINARY_DIR}/python)
  set(_std ${CMAKE_CURRENT_BINARY_DIR}/std_proto)
  set(_proto ${PROJECT_SOURCE_DIR}/proto/cathplan/v1/cathplan.proto)
  set(_health ${CATHPLAN_GRPC_PROTO_DIR}/grpc/health/v1/health.proto)
  set(_reflection ${CATHPLAN_GRPC_PROTO_DIR}/grpc/reflection/v1alpha/reflection.proto)
  set(_stubs
    ${_py}/cathplan/v1/cathplan_pb2.py ${_py}/cathplan/v1/cathplan_pb2_grpc.py
    ${_py}/grpc_std/health_pb2.py ${_py}/grpc_std/health_pb2_grpc.py
    ${_py}/grpc_std/reflection_pb2.py ${_py}/grpc_std/reflection_pb2_grpc.py)
  set(_protoc_py $<TARGET_FILE:protobuf::protoc> --python_out=${_py} --grpc_python_out=${_py}
    --plugin=protoc-gen-grpc_python=${CATHPLAN_GRPC_PYTHON_PLUGIN})
  add_custom_command(OUTPUT ${_stubs}
    COMMAND ${CMAKE_COMMAND} -E make_directory ${_py} ${_std}/grpc_std
    COMMAND ${CMAKE_COMMAND} -E copy ${_health} ${_std}/grpc_std/health.proto
    COMMAND ${CMAKE_COMMAND} -E copy ${_reflection} ${_std}/grpc_std/reflection.proto
    COMMAND ${_protoc_py} -I ${PROJECT_SOURCE_DIR}/proto ${_proto}
    COMMAND ${_protoc_py} -I ${_std} ${_std}/grpc_std/health.proto ${_std}/grpc_std/reflection.proto
    DEPENDS ${_proto} ${_health} ${_reflection}
    COMMENT "Generating the Python stubs in ${_py}")
  file(GLOB _py_sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/python/cathplan_client/*.py)
  set(_py_copies "")
  foreach(src ${_py_sources})
    get_filename_component(_name ${src} NAME)
    add_custom_command(OUTPUT ${_py}/cathplan_client/${_name}
      COMMAND ${CMAKE_COMMAND} -E copy ${src} ${_py}/cathplan_client/${_name}
      DEPENDS ${src})
    list(APPEND _py_copies ${_py}/cathplan_client/${_name})
  endforeach()
  # The planner's defaults (trajectory centre and size, step, ...) from the library itself.
  add_executable(cathplan_python_defaults python/defaults_main.cc)
  cathplan_target(cathplan_python_defaults)
  target_link_libraries(cathplan_python_defaults PRIVATE cathplan::planner)
  add_custom_command(OUTPUT ${_py}/cathplan_client/_defaults.py
    COMMAND ${CMAKE_COMMAND} -E make_directory ${_py}/cathplan_client
    COMMAND cathplan_python_defaults ${_py}/cathplan_client/_defaults.py
    DEPENDS cathplan_python_defaults)
  add_custom_target(cathplan_python_client ALL DEPENDS ${_stubs} ${_py_copies} ${_py}/cathplan_client/_defaults.py)
  if(CATHPLAN_BUILD_TESTS)
    enable_testing()
    # The Python client end to end, against cathplan_test_server, compared with `cathplan`.
    add_test(NAME server_python_e2e
      COMMAND /usr/bin/python3 ${PROJECT_SOURCE_DIR}/tests/server/python_e2e.py
              --server $<TARGET_FILE:cathplan_test_server> --cli $<TARGET_FILE:cathplan>)
    set_tests_properties(server_python_e2e PROPERTIES TIMEOUT 120 ENVIRONMENT "PYTHONPATH=${_py}")
    # The Track RPC from Python: the whole simulated experiment, compared with `cathplan track`.
    add_test(NAME server_python_track_e2e
      COMMAND /usr/bin/python3 ${PROJECT_SOURCE_DIR}/tests/server/python_track_e2e.py
              --server $<TARGET_FILE:cathplan_test_server> --cli $<TARGET_FILE:cathplan>)
    set_tests_properties(server_python_track_e2e PROPERTIES TIMEOUT 300 ENVIRONMENT "PYTHONPATH=${_py}")
  endif()
else()
  message(WARNING "grpc_python_plugin not found (Debian: protobuf-compiler-grpc): no Python client")
endif()
