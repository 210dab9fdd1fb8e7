cmake_minimum_required(VERSION 3.25)
project(posecast VERSION 0.2.0 LANGUAGES CXX)

option(POSECAST_BUILD_TESTS "Build the GoogleTest suites" ON)
option(POSECAST_BUILD_BENCH "Build the Google Benchmark microbenchmarks and the load test" ON)
option(POSECAST_BUILD_APPS "Build the server and client binaries" ON)
option(POSECAST_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)
option(POSECAST_SIMD_REF "Use the scalar reference path instead of SSE everywhere" OFF)
option(POSECAST_FUZZ "Build the libFuzzer targets (needs clang)" OFF)
option(POSECAST_TSAN "Build with ThreadSanitizer (for the threaded server tests)" OFF)

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)

add_compile_options(-Wall -Wextra -Wpedantic)
if(POSECAST_SANITIZE)
  # Without three of UBSan's checks, which cost a third of the ASan build's
  # compile time (server/ws_session.cpp: 71.6 s with them, 49.0 s without,
  # alone on the 2-core VM), whose findings ASan or the code already rule out:
  # null (a null dereference faults under ASan), alignment (the wire readers
  # assemble fields byte by byte, proto/byte_io.h, and SSE's aligned loads
  # fault by themselves) and vptr (the code casts no polymorphic class).
  add_compile_options(-fsanitize=address,undefined -fno-sanitize=vptr,alignment,null -fno-omit-frame-pointer
                      -fno-sanitize-recover=undefined)
  add_link_options(-fsanitize=address,undefined)
endif()
if(POSECAST_TSAN)
  add_compile_options(-fsanitize=thread -Wno-tsan)
  add_link_options(-fsanitize=thread)
endif()
# Line tables only (-g1: reports still name file:line) in the sanitizer
# builds, and -O1 as the sanitizers' documentation advises, except that the
# ASan build compiles at -O0 all but the hot path (anim/, proto/:
# POSECAST_HOT_PATH_OPTIONS), where its tests spend their time. The cost of
# these builds is the code generated for Boost.Beast/Asio's templates:
# server/ws_session.cpp took 142 s under ASan at -O2 -g, 51 s at -O1 -g1 and
# 29 s at -O0 -g1 (measured alone on the 2-core VM). TSan stays at -O1: it
# builds only the threaded tests, and at -O0 server_test's tick cadence
# skipped ticks on the loaded VM.
if(POSECAST_SANITIZE)
  add_compile_options(-O0 -g1)
  set(POSECAST_HOT_PATH_OPTIONS -O1)
elseif(POSECAST_TSAN OR POSECAST_FUZZ)
  add_compile_options(-O1 -g1)
endif()
if(POSECAST_FUZZ)
  add_compile_options(-fsanitize=fuzzer-no-link,address,undefined -fno-omit-frame-pointer)
  add_link_options(-fsanitize=address,undefined)
  # clang 14 with libstdc++ 12 chokes on <ranges>, which nlohmann (also inside tinygltf) pulls in.
  add_compile_definitions(JSON_HAS_RANGES=0)
endif()

find_package(TinyGLTF REQUIRED)
find_package(nlohmann_json 3 REQUIRED)
find_package(tl-expected REQUIRED)
find_package(fmt REQUIRED)
find_package(glm REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(STB REQUIRED IMPORTED_TARGET stb)

# posecast/version.h (posecast::kVersion, kGitCommit, version_line): the one
# version above plus the commit it was built from, regenerated at every build.
find_package(Git QUIET)
set(POSECAST_GENERATED_DIR ${PROJECT_BINARY_DIR}/generated)
add_custom_target(posecast_version_header
  COMMAND ${CMAKE_COMMAND} -DSOURCE_DIR=${PROJECT_SOURCE_DIR} "-DGIT_EXECUTABLE=${GIT_EXECUTABLE}"
          -DPOSECAST_VERSION=${PROJECT_VERSION} -DTEMPLATE=${PROJECT_SOURCE_DIR}/cmake/version.h.in
          -DOUTPUT=${POSECAST_GENERATED_DIR}/posecast/version.h -P ${PROJECT_SOURCE_DIR}/cmake/version.cmake
  BYPRODUCTS ${POSECAST_GENERATED_DIR}/posecast/version.h
  VERBATIM)
add_library(posecast_version INTERFACE)
target_include_directories(posecast_version INTERFACE ${POSECAST_GENERATED_DIR})
add_dependencies(posecast_version posecast_version_header)

add_subdirectory(anim)
add_subdirectory(proto)
add_subdirectory(netsim)
add_subdirectory(vmc)
if(POSECAST_BUILD_APPS)
  find_package(Boost 1.81 REQUIRED CONFIG)
  find_package(CLI11 REQUIRED)
  find_package(Threads REQUIRED)
  add_subdirectory(client)
  add_subdirectory(server)
endif()
if(POSECAST_BUILD_BENCH AND POSECAST_BUILD_APPS)
  find_package(benchmark REQUIRED)
  add_subdirectory(bench)
endif()
# After the apps and the load test (it installs them), before the tests (they
# read POSECAST_MAN_PAGES).
if(POSECAST_BUILD_APPS)
  add_subdirectory(packaging)
endif()
if(POSECAST_BUILD_TESTS)
  find_package(GTest REQUIRED)
  enable_testing()
  add_subdirectory(tests)
endif()
if(POSECAST_FUZZ)
  add_subdirectory(fuzz)
endif()
