cmake_minimum_required(VERSION 3.25)
project(shardcast VERSION 0.1.0 LANGUAGES CXX)

# The build matrix is small on purpose: Release for the main job and benchmarks, and an
# ASan+UBSan build (clang, so the libFuzzer target can live in it) that the test command uses.
option(SHARDCAST_WERROR "Treat compiler warnings as errors (the CI build sets it)" OFF)
option(SHARDCAST_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)
option(SHARDCAST_FUZZ "Build the libFuzzer targets (needs clang)" OFF)
option(SHARDCAST_BENCHMARKS "Build the Google Benchmark programs" ON)
option(SHARDCAST_TESTS "Build the unit tests" ON)
# A cluster node builds what it runs: a worker node needs neither the service (gRPC,
# Protobuf) nor the viewer's window (GLFW, X) nor the report's plots (python3-matplotlib).
option(SHARDCAST_SERVICE "Build the server, its gRPC service and the command-line clients" ON)
option(SHARDCAST_VIEWER "Build shardcast-view, the interactive window (GLFW, X11)" ON)
option(SHARDCAST_REPORT "Build shardcast-bench, the results report (plots with python3)" ON)
if(NOT SHARDCAST_SERVICE AND (SHARDCAST_VIEWER OR SHARDCAST_REPORT))
  message(FATAL_ERROR "SHARDCAST_VIEWER and SHARDCAST_REPORT are clients of the service: "
                      "they need SHARDCAST_SERVICE=ON")
endif()

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

list(APPEND CMAKE_MODULE_PATH ${CMAKE_CURRENT_SOURCE_DIR}/cmake)
include(ShardcastOptions)

find_package(absl CONFIG REQUIRED)
find_package(spdlog CONFIG REQUIRED)
find_package(fmt CONFIG REQUIRED)
find_package(glm CONFIG REQUIRED)
find_package(CLI11 CONFIG REQUIRED)
find_package(nlohmann_json CONFIG REQUIRED)
find_package(OpenImageIO CONFIG REQUIRED)
# Debian's OpenImageIO config names /usr/include/opencv4 among its include directories although
# nothing of OpenCV is needed to use it; drop the path rather than install OpenCV's headers.
get_target_property(_oiio_includes OpenImageIO::OpenImageIO INTERFACE_INCLUDE_DIRECTORIES)
list(FILTER _oiio_includes EXCLUDE REGEX "opencv")
set_target_properties(OpenImageIO::OpenImageIO PROPERTIES
  INTERFACE_INCLUDE_DIRECTORIES "${_oiio_includes}")
# The GPU caster: GLVND's libOpenGL (GL 4.5 core entry points) and libEGL (headless contexts).
find_package(OpenGL REQUIRED COMPONENTS OpenGL EGL)
if(SHARDCAST_SERVICE)
  # The service: gRPC and Protobuf (protoc and gRPC's C++ plugin generate proto/'s code).
  find_package(Protobuf REQUIRED)
  find_package(gRPC CONFIG REQUIRED)
endif()

# Where the shared scenes live (../shared beside the checkout); tests read them from here.
set(SHARDCAST_SHARED_DIR "${CMAKE_CURRENT_SOURCE_DIR}/../shared" CACHE PATH
    "The shared/ folder with conventions and scenes")

add_subdirectory(scene)
add_subdirectory(gpu)
add_subdirectory(worker)
if(SHARDCAST_SERVICE)
  add_subdirectory(proto)
  add_subdirectory(server)
  add_subdirectory(client)
endif()

if(SHARDCAST_TESTS OR SHARDCAST_BENCHMARKS OR SHARDCAST_FUZZ)
  enable_testing()
  add_subdirectory(tests)
endif()
