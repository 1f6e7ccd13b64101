# The one schema: generated C++ messages and gRPC stubs in one library, and the JSON
# helpers that every interface shares.
add_library(cathplan_proto cathplan/v1/cathplan.proto json.cc)
add_library(cathplan::proto ALIAS cathplan_proto)
target_link_libraries(cathplan_proto PUBLIC protobuf::libprotobuf gRPC::grpc++)
target_include_directories(cathplan_proto PUBLIC ${CMAKE_CURRENT_BINARY_DIR} ${PROJECT_SOURCE_DIR})
protobuf_generate(TARGET cathplan_proto LANGUAGE cpp
  IMPORT_DIRS ${CMAKE_CURRENT_SOURCE_DIR} PROTOC_OUT_DIR ${CMAKE_CURRENT_BINARY_DIR})
protobuf_generate(TARGET cathplan_proto LANGUAGE grpc
  GENERATE_EXTENSIONS .grpc.pb.h .grpc.pb.cc
  PLUGIN "protoc-gen-grpc=$<TARGET_FILE:gRPC::grpc_cpp_plugin>"
  IMPORT_DIRS ${CMAKE_CURRENT_SOURCE_DIR} PROTOC_OUT_DIR ${CMAKE_CURRENT_BINARY_DIR})
