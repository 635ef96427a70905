# Another project using the C++ client (docs/cpp-client.md), either way:
#   installed: cmake -S . -B build -DCMAKE_PREFIX_PATH=/where/it/was/installed
#   from a checkout: cmake -S . -B build -DCLAMP_PLANNER_SOURCE_DIR=/path/to/clamp-planner
cmake_minimum_required(VERSION 3.16)
project(clamp_consumer LANGUAGES CXX)

set(CLAMP_PLANNER_SOURCE_DIR "" CACHE PATH "A clamp-planner checkout (else: find_package)")
if(CLAMP_PLANNER_SOURCE_DIR)
  add_subdirectory("${CLAMP_PLANNER_SOURCE_DIR}/clients/cpp" clamp_planner_client)
  set(clamp_planner_client_VERSION "(source)")
else()
  find_package(clamp_planner_client 0.1 REQUIRED)
endif()

add_executable(clamp_consumer main.cpp)
target_compile_features(clamp_consumer PRIVATE cxx_std_17)
target_compile_definitions(clamp_consumer PRIVATE
  CLAMP_CLIENT_VERSION="${clamp_planner_client_VERSION}")
target_link_libraries(clamp_consumer PRIVATE clamp::planner_client)
