# ctest: unit tests (no server), server tests (the real `clamp-planner serve` and the Rust
# side's fixtures) and the installed package used through find_package.
find_package(GTest REQUIRED CONFIG)  # Debian's libgtest-dev ships GTestConfig.cmake
include(GoogleTest)

get_filename_component(_repo "${CMAKE_CURRENT_SOURCE_DIR}/../../.." ABSOLUTE)
set(CLAMP_PLANNER_BIN "${_repo}/target/debug/clamp-planner" CACHE FILEPATH
    "The clamp-planner binary the server tests start ($CLAMP_PLANNER_BIN overrides it)")
set(CLAMP_CLIENT_FIXTURES_DIR "${_repo}/target/cpp-client/fixtures" CACHE PATH
    "Where write_client_fixtures wrote the fixtures ($CLAMP_FIXTURES_DIR overrides it)")

# The tests use the library's internal headers and the generated messages.
add_library(clamp_client_test_support STATIC test_server.cpp fixtures.cpp)
target_include_directories(clamp_client_test_support PUBLIC
  "${CMAKE_CURRENT_SOURCE_DIR}" "${CMAKE_CURRENT_SOURCE_DIR}/../src"
  "$<TARGET_PROPERTY:clamp_planner_proto,INTERFACE_INCLUDE_DIRECTORIES>")
target_link_libraries(clamp_client_test_support PUBLIC clamp::planner_client PkgConfig::CLAMP_GRPC
                      GTest::gtest)
target_compile_definitions(clamp_client_test_support PRIVATE
  CLAMP_PLANNER_BIN_DEFAULT="${CLAMP_PLANNER_BIN}"
  CLAMP_FIXTURES_DIR_DEFAULT="${CLAMP_CLIENT_FIXTURES_DIR}")
target_compile_options(clamp_client_test_support PRIVATE ${CLAMP_CLIENT_WARNINGS})
add_dependencies(clamp_client_test_support clamp_planner_proto)

add_executable(clamp_client_unit_tests unit_tests.cpp ekf_tests.cpp)
target_link_libraries(clamp_client_unit_tests PRIVATE clamp_client_test_support clamp_lf
                      GTest::gtest_main)
target_compile_options(clamp_client_unit_tests PRIVATE ${CLAMP_CLIENT_WARNINGS})
gtest_discover_tests(clamp_client_unit_tests TEST_PREFIX "unit." DISCOVERY_TIMEOUT 60
                     NO_PRETTY_VALUES)

add_executable(clamp_client_server_tests server_tests.cpp fixture_tests.cpp)
target_link_libraries(clamp_client_server_tests PRIVATE clamp_client_test_support clamp_lf
                      GTest::gtest_main)
target_compile_definitions(clamp_client_server_tests PRIVATE
  CLAMP_DEMO_PATH="$<TARGET_FILE:clamp_planner_demo>")
target_compile_options(clamp_client_server_tests PRIVATE ${CLAMP_CLIENT_WARNINGS})
add_dependencies(clamp_client_server_tests clamp_planner_demo)
# Listed when ctest runs, not at build time: the fixture cases come from the manifest that
# scripts/test writes just before. Each test is its own process with its own server.
gtest_discover_tests(clamp_client_server_tests TEST_PREFIX "server." DISCOVERY_MODE PRE_TEST
                     DISCOVERY_TIMEOUT 60 NO_PRETTY_VALUES PROPERTIES LABELS server TIMEOUT 120)

if(CLAMP_CLIENT_INSTALL)
  # The installed package from another project: install into the build tree, then configure,
  # build and run examples/consumer with find_package(clamp_planner_client).
  add_test(NAME package.find_package_consumer
           COMMAND "${CMAKE_COMMAND}"
                   -DCLIENT_BUILD_DIR=${PROJECT_BINARY_DIR}
                   -DCONSUMER_SOURCE_DIR=${PROJECT_SOURCE_DIR}/examples/consumer
                   -DWORK_DIR=${CMAKE_CURRENT_BINARY_DIR}/package-test
                   -DCONFIG=$<CONFIG>
                   -P "${CMAKE_CURRENT_SOURCE_DIR}/find_package_test.cmake")
  set_tests_properties(package.find_package_consumer PROPERTIES LABELS package TIMEOUT 300)
endif()
