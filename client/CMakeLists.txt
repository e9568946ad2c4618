# The service's clients: the connection every client shares, the `shardcast` command line and the
# `shardcast-view` window.
add_library(shardcast_client connection.cpp)
add_library(shardcast::client ALIAS shardcast_client)
target_link_libraries(shardcast_client
  PUBLIC shardcast::wire CLI11::CLI11 absl::status absl::statusor
  PRIVATE shardcast::image absl::strings fmt::fmt)
shardcast_target_defaults(shardcast_client)

add_subdirectory(view)

add_executable(shardcast cli/main.cpp cli/camera_path.cpp)
target_link_libraries(shardcast PRIVATE shardcast::client shardcast::cli shardcast::image
                                        absl::strings nlohmann_json::nlohmann_json fmt::fmt)
shardcast_target_defaults(shardcast)
install(TARGETS shardcast)
