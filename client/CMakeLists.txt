# The service's clients: the connection every client shares, the `shardcast` command line and the
# `shardcast-view` window.
add_library(shardcast_client connection.cpp)
add_library(shardcast::client ALIAS shardcast_client)
target_link_libraries(shardcast_client
  PUBLIC shardcast::wire CLI11::CLI11 absl::status absl::statusor
  PRIVATE shardcast::image absl::strings fmt::fmt)
shardcast_target_defaults(shardcast_client)
shardcast_front_end(shardcast_client)

add_subdirectory(view)  # the camera control (no GL); the window with SHARDCAST_VIEWER

add_executable(shardcast cli/main.cpp cli/camera_path.cpp cli/motion_bench.cpp)
target_link_libraries(shardcast PRIVATE shardcast::client shardcast::cli shardcast::image
                                        absl::strings nlohmann_json::nlohmann_json fmt::fmt)
shardcast_target_defaults(shardcast)
shardcast_front_end(shardcast)
install(TARGETS shardcast)

if(NOT SHARDCAST_REPORT)
  return()
endif()
# The benchmarks through the client: the results report (docs/results) on localhost clusters.
# Its plots need Debian's python3 with python3-matplotlib (not a virtual environment's).
find_program(SHARDCAST_PYTHON3 NAMES python3 PATHS /usr/bin NO_DEFAULT_PATH)
if(NOT SHARDCAST_PYTHON3)
  find_program(SHARDCAST_PYTHON3 NAMES python3 REQUIRED)
endif()
# The cost model past one machine (bench/scale_*): its pure part a library of its own, so its
# test links it without the rest of the benchmarks; MPI- and GL-free, as every client.
add_library(shardcast_scale_model bench/scale_model.cpp)
add_library(shardcast::scale_model ALIAS shardcast_scale_model)
target_include_directories(shardcast_scale_model PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(shardcast_scale_model
  PUBLIC shardcast::worker_messages shardcast::scene absl::status absl::statusor glm::glm
  PRIVATE shardcast::gpu_plan fmt::fmt)
shardcast_target_defaults(shardcast_scale_model)

add_executable(shardcast-bench bench/main.cpp bench/report.cpp bench/report_tables.cpp
                               bench/local_cluster.cpp bench/scale_command.cpp)
target_link_libraries(shardcast-bench PRIVATE shardcast::client shardcast::gpu_plan
                                              shardcast::scene shardcast::image
                                              shardcast::scale_model shardcast::composite
                                              shardcast::cli nlohmann_json::nlohmann_json
                                              spdlog::spdlog
                                              fmt::fmt)
target_compile_definitions(shardcast-bench PRIVATE
  SHARDCAST_SERVER_PATH="$<TARGET_FILE:shardcast-server>"
  SHARDCAST_WORKER_PATH="$<TARGET_FILE:shardcast-worker>"
  SHARDCAST_PYTHON3="${SHARDCAST_PYTHON3}"
  SHARDCAST_PLOT_SCRIPT="${CMAKE_CURRENT_SOURCE_DIR}/bench/plot_report.py"
  SHARDCAST_SCALE_PLOT_SCRIPT="${CMAKE_CURRENT_SOURCE_DIR}/bench/scale_plot.py"
  SHARDCAST_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
  SHARDCAST_SHARED_SCENES_DIR="${SHARDCAST_SHARED_DIR}/scenes")
add_dependencies(shardcast-bench shardcast-server shardcast-worker)
shardcast_target_defaults(shardcast-bench)
shardcast_front_end(shardcast-bench)
