# clamp-planner's C++ client (docs/cpp-client.md): the library `clamp_planner_client`
# (clamp::PlannerClient over gRPC), the CLAMP-LF example `clamp_planner_demo` (Eigen3) and the
# tests (GoogleTest, against the real server). Built against Debian's packages: libgrpc++-dev,
# libprotobuf-dev, protobuf-compiler, protobuf-compiler-grpc, libeigen3-dev, libgtest-dev,
# pkg-config. The gRPC stubs are generated at build time from the repository's proto/.
cmake_minimum_required(VERSION 3.16)
project(clamp_planner_client VERSION 0.1.0 LANGUAGES CXX)

if(CMAKE_SOURCE_DIR STREQUAL CMAKE_CURRENT_SOURCE_DIR)
  set(CLAMP_CLIENT_TOP_LEVEL ON)
else()
  set(CLAMP_CLIENT_TOP_LEVEL OFF)
endif()

option(CLAMP_CLIENT_BUILD_EXAMPLES "Build clamp_planner_demo (needs Eigen3)" ${CLAMP_CLIENT_TOP_LEVEL})
option(CLAMP_CLIENT_BUILD_TESTS "Build the tests (needs GoogleTest and Eigen3)" ${CLAMP_CLIENT_TOP_LEVEL})
option(CLAMP_CLIENT_INSTALL "Generate the install rules and the CMake package" ${CLAMP_CLIENT_TOP_LEVEL})
option(CLAMP_CLIENT_WERROR "Treat warnings in the client's own sources as errors" OFF)
set(CLAMP_CLIENT_PROTO_DIR "${CMAKE_CURRENT_SOURCE_DIR}/../../proto" CACHE PATH
    "Directory holding clamp/v1/planner.proto (the repository's proto/)")

if(CLAMP_CLIENT_TOP_LEVEL AND NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE RelWithDebInfo CACHE STRING "Build type" FORCE)
endif()

include(GNUInstallDirs)
find_package(PkgConfig REQUIRED)
# Debian's gRPC ships no CMake package, only pkg-config files.
pkg_check_modules(CLAMP_GRPC REQUIRED IMPORTED_TARGET grpc++ protobuf)
find_program(CLAMP_PROTOC protoc REQUIRED)
find_program(CLAMP_GRPC_CPP_PLUGIN grpc_cpp_plugin REQUIRED)

# proto3 `optional` (LinkPrediction.raw_series, epsilon, delta) needs protoc >= 3.15, and the
# generated code must match the library's version.
execute_process(COMMAND "${CLAMP_PROTOC}" --version OUTPUT_VARIABLE _protoc_version
                OUTPUT_STRIP_TRAILING_WHITESPACE)
string(REGEX MATCH "[0-9]+\\.[0-9]+(\\.[0-9]+)?" _protoc_version "${_protoc_version}")
if(_protoc_version VERSION_LESS 3.15)
  message(FATAL_ERROR "protoc ${_protoc_version} is too old: proto3 optional fields need >= 3.15")
endif()

# --- generated stubs (clamp/v1/planner.{pb,grpc.pb}.{h,cc}) ------------------------------------
set(_proto "${CLAMP_CLIENT_PROTO_DIR}/clamp/v1/planner.proto")
if(NOT EXISTS "${_proto}")
  message(FATAL_ERROR "no ${_proto}: set CLAMP_CLIENT_PROTO_DIR to the repository's proto/")
endif()
set(_gen "${CMAKE_CURRENT_BINARY_DIR}/gen")
set(_gen_files
    "${_gen}/clamp/v1/planner.pb.h" "${_gen}/clamp/v1/planner.pb.cc"
    "${_gen}/clamp/v1/planner.grpc.pb.h" "${_gen}/clamp/v1/planner.grpc.pb.cc")
add_custom_command(
  OUTPUT ${_gen_files}
  COMMAND "${CMAKE_COMMAND}" -E make_directory "${_gen}"
  COMMAND "${CLAMP_PROTOC}" -I "${CLAMP_CLIENT_PROTO_DIR}"
          --cpp_out "${_gen}" --grpc_out "${_gen}"
          "--plugin=protoc-gen-grpc=${CLAMP_GRPC_CPP_PLUGIN}" "${_proto}"
  DEPENDS "${_proto}"
  COMMENT "protoc + grpc_cpp_plugin: clamp/v1/planner.proto"
  VERBATIM)

# Generated code without the client's warning flags.
add_library(clamp_planner_proto OBJECT ${_gen_files})
set_target_properties(clamp_planner_proto PROPERTIES POSITION_INDEPENDENT_CODE ON)
target_compile_features(clamp_planner_proto PUBLIC cxx_std_17)
target_include_directories(clamp_planner_proto PUBLIC "$<BUILD_INTERFACE:${_gen}>")
target_link_libraries(clamp_planner_proto PUBLIC PkgConfig::CLAMP_GRPC)

set(CLAMP_CLIENT_WARNINGS -Wall -Wextra -Wpedantic -Wshadow -Wconversion -Wno-sign-conversion)
if(CLAMP_CLIENT_WERROR)
  list(APPEND CLAMP_CLIENT_WARNINGS -Werror)
endif()

# --- the library ------------------------------------------------------------------------------
add_library(clamp_planner_client
  src/planner_client.cpp
  src/convert.cpp
  src/error.cpp
  src/types.cpp
  $<TARGET_OBJECTS:clamp_planner_proto>)
add_library(clamp::planner_client ALIAS clamp_planner_client)
target_compile_features(clamp_planner_client PUBLIC cxx_std_17)
target_compile_options(clamp_planner_client PRIVATE ${CLAMP_CLIENT_WARNINGS})
target_include_directories(clamp_planner_client
  PUBLIC "$<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>"
         "$<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>"
  PRIVATE "${_gen}" "${CMAKE_CURRENT_SOURCE_DIR}/src")
# The public headers include neither gRPC nor protobuf, but a static library's users link them.
target_link_libraries(clamp_planner_client PRIVATE PkgConfig::CLAMP_GRPC)
add_dependencies(clamp_planner_client clamp_planner_proto)
set_target_properties(clamp_planner_client PROPERTIES
  EXPORT_NAME planner_client
  VERSION ${PROJECT_VERSION}
  SOVERSION ${PROJECT_VERSION_MAJOR})

if(CLAMP_CLIENT_INSTALL)
  include(CMakePackageConfigHelpers)
  set(_cmake_dir "${CMAKE_INSTALL_LIBDIR}/cmake/clamp_planner_client")
  install(TARGETS clamp_planner_client EXPORT clamp_planner_client_targets
    ARCHIVE DESTINATION "${CMAKE_INSTALL_LIBDIR}"
    LIBRARY DESTINATION "${CMAKE_INSTALL_LIBDIR}"
    RUNTIME DESTINATION "${CMAKE_INSTALL_BINDIR}")
  install(DIRECTORY include/clamp DESTINATION "${CMAKE_INSTALL_INCLUDEDIR}")
  install(EXPORT clamp_planner_client_targets NAMESPACE clamp::
          DESTINATION "${_cmake_dir}" FILE clamp_planner_clientTargets.cmake)
  configure_package_config_file(cmake/clamp_planner_clientConfig.cmake.in
    "${CMAKE_CURRENT_BINARY_DIR}/clamp_planner_clientConfig.cmake"
    INSTALL_DESTINATION "${_cmake_dir}")
  write_basic_package_version_file(
    "${CMAKE_CURRENT_BINARY_DIR}/clamp_planner_clientConfigVersion.cmake"
    COMPATIBILITY SameMinorVersion)
  install(FILES "${CMAKE_CURRENT_BINARY_DIR}/clamp_planner_clientConfig.cmake"
                "${CMAKE_CURRENT_BINARY_DIR}/clamp_planner_clientConfigVersion.cmake"
          DESTINATION "${_cmake_dir}")
endif()

# --- the CLAMP-LF example -------------------------------------------------------------------
if(CLAMP_CLIENT_BUILD_EXAMPLES OR CLAMP_CLIENT_BUILD_TESTS)
  find_package(Eigen3 3.3 REQUIRED NO_MODULE)
  # World, EKF and loop: a library of their own so that the tests can check them.
  add_library(clamp_lf STATIC examples/clamp_lf.cpp)
  target_include_directories(clamp_lf PUBLIC "${CMAKE_CURRENT_SOURCE_DIR}/examples")
  target_link_libraries(clamp_lf PUBLIC clamp::planner_client Eigen3::Eigen)
  target_compile_options(clamp_lf PRIVATE ${CLAMP_CLIENT_WARNINGS})
  add_executable(clamp_planner_demo examples/demo.cpp)
  target_link_libraries(clamp_planner_demo PRIVATE clamp_lf)
  target_compile_options(clamp_planner_demo PRIVATE ${CLAMP_CLIENT_WARNINGS})
endif()

# --- tests ----------------------------------------------------------------------------------
if(CLAMP_CLIENT_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
