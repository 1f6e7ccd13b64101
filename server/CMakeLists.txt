# `cathplan serve`: the gRPC service cathplan.v1.CatheterPlanner with health checking and
# reflection (server.h), its limits, the model store, and the programs built on it.
# OpenSSL (libcrypto): SHA-256 and CRYPTO_memcmp for the tokens, X.509 checks of the TLS files.
find_package(OpenSSL REQUIRED)
add_library(cathplan_server server.cc service.cc design_experiment.cc model_store.cc server_options.cc access.cc access_interceptor.cc
            tls.cc track_service.cc stabilize_service.cc)
add_library(cathplan::server ALIAS cathplan_server)
cathplan_target(cathplan_server)
target_link_libraries(cathplan_server PUBLIC cathplan::planner cathplan::calibration cathplan::tracking gRPC::grpc++
                      PRIVATE gRPC::grpc++_reflection OpenSSL::Crypto)

# The server as a program of its own (the same as `cathplan serve`), for tests and benchmarks.
add_executable(cathplan_test_server test_server_main.cc)
cathplan_target(cathplan_test_server)
target_link_libraries(cathplan_test_server PRIVATE cathplan::server CLI11::CLI11)

# The load generator: queries/s and p50/p99 latency on loopback (README § Server).
add_executable(cathplan_load load_main.cc)
cathplan_target(cathplan_load)
target_link_libraries(cathplan_load PRIVATE cathplan::server cathplan::client CLI11::CLI11)
target_compile_definitions(cathplan_load PRIVATE CATHPLAN_MAKE_CERTS="${PROJECT_SOURCE_DIR}/scripts/make-certs.sh")

# The Track RPC's time per control step on loopback (README § Closed-loop tracking).
add_executable(cathplan_track_load track_load_main.cc)
cathplan_target(cathplan_track_load)
target_link_libraries(cathplan_track_load PRIVATE cathplan::server cathplan::client CLI11::CLI11)

# End-to-end tests (tests/server/): they need the server and the clients, so they are
# built here rather than by tests/CMakeLists.txt's *_test.cc glob (hence their names).
if(CATHPLAN_BUILD_TESTS)
  enable_testing()
  find_package(GTest REQUIRED)
  include(GoogleTest)
  set(_tests ${PROJECT_SOURCE_DIR}/tests/server)
  foreach(name server_e2e server_bad_requests server_concurrency server_security server_calibrate server_replay
               server_design server_track server_stabilize)
    add_executable(${name}_tests ${_tests}/${name}.cc)
    cathplan_target(${name}_tests)
    target_link_libraries(${name}_tests PRIVATE cathplan::server cathplan::client cathplan_grpc_health
                          GTest::gtest_main)
    target_compile_definitions(${name}_tests PRIVATE CATHPLAN_CLI="$<TARGET_FILE:cathplan>"
      CATHPLAN_TEST_SERVER="$<TARGET_FILE:cathplan_test_server>"
      CATHPLAN_MAKE_CERTS="${PROJECT_SOURCE_DIR}/scripts/make-certs.sh")
    add_dependencies(${name}_tests cathplan cathplan_test_server)
    gtest_discover_tests(${name}_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 120)
  endforeach()
endif()

# The request fuzzer (tests/fuzz/request_fuzzer.cc): every request message of the service,
# sent to a server in the same process. With libFuzzer in a clang build of its own
# (scripts/fuzz.sh --target request, CATHPLAN_FUZZERS=ON); here, its seeds replayed once.
option(CATHPLAN_FUZZERS "Build the libFuzzer targets (clang; scripts/fuzz.sh)" OFF)
if(CATHPLAN_FUZZERS)
  add_executable(request_fuzzer ${PROJECT_SOURCE_DIR}/tests/fuzz/request_fuzzer.cc)
  target_link_libraries(request_fuzzer PRIVATE cathplan::server)
  target_include_directories(request_fuzzer PRIVATE ${PROJECT_SOURCE_DIR})
  target_link_options(request_fuzzer PRIVATE -fsanitize=fuzzer)
endif()
if(CATHPLAN_BUILD_TESTS)
  add_executable(request_fuzzer_replay ${PROJECT_SOURCE_DIR}/tests/fuzz/request_fuzzer.cc
                 ${PROJECT_SOURCE_DIR}/tests/fuzz/replay_main.cc)
  cathplan_target(request_fuzzer_replay)
  target_link_libraries(request_fuzzer_replay PRIVATE cathplan::server)
  add_test(NAME request_fuzz_replay COMMAND request_fuzzer_replay ${PROJECT_SOURCE_DIR}/tests/fuzz/request_corpus)
  set_tests_properties(request_fuzz_replay PROPERTIES TIMEOUT 120)
endif()

# The model parser's fuzz target (tests/fuzz/, scripts/fuzz.sh) builds with clang and
# libFuzzer apart from this g++ build; registered only where clang can link it.
if(CATHPLAN_BUILD_TESTS)
  find_program(CATHPLAN_CLANGXX clang++)
  if(CATHPLAN_CLANGXX AND NOT DEFINED CATHPLAN_HAVE_LIBFUZZER)
    set(_probe ${CMAKE_CURRENT_BINARY_DIR}/libfuzzer_probe.cc)
    file(WRITE ${_probe} "extern \"C\" int LLVMFuzzerTestOneInput(const char*, unsigned long) { return 0; }\n")
    execute_process(COMMAND ${CATHPLAN_CLANGXX} -fsanitize=fuzzer ${_probe} -o ${CMAKE_CURRENT_BINARY_DIR}/libfuzzer_probe
                    RESULT_VARIABLE _rc OUTPUT_QUIET ERROR_QUIET)
    if(_rc EQUAL 0)
      set(CATHPLAN_HAVE_LIBFUZZER ON CACHE INTERNAL "clang++ links -fsanitize=fuzzer")
    else()
      set(CATHPLAN_HAVE_LIBFUZZER OFF CACHE INTERNAL "clang++ links -fsanitize=fuzzer")
    endif()
  endif()
  if(CATHPLAN_HAVE_LIBFUZZER)
    add_test(NAME model_fuzz COMMAND bash ${PROJECT_SOURCE_DIR}/scripts/fuzz.sh
             --build-dir ${CMAKE_BINARY_DIR}/fuzz --time 10)
    # The first run builds the fuzzer (clang, ASan): minutes on a busy 2-core machine.
    set_tests_properties(model_fuzz PROPERTIES TIMEOUT 1200 SKIP_RETURN_CODE 77)
  else()
    message(STATUS "clang++ with libFuzzer not found: no model_fuzz test (scripts/setup.sh installs clang)")
  endif()
endif()

# The token check's own cost (server/access_bench.cc, README § Security "Cost").
if(CATHPLAN_BUILD_BENCHMARKS)
  find_package(benchmark REQUIRED)
  add_executable(cathplan_bench_access access_bench.cc)
  cathplan_target(cathplan_bench_access)
  target_link_libraries(cathplan_bench_access PRIVATE cathplan::server benchmark::benchmark)
endif()
