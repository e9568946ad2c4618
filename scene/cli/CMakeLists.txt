# The scene command-line tools, and the camera flags that every rendering program shares.
add_library(shardcast_cli camera_flags.cpp)
add_library(shardcast::cli ALIAS shardcast_cli)
target_link_libraries(shardcast_cli PUBLIC shardcast::scene CLI11::CLI11 PRIVATE fmt::fmt)
shardcast_target_defaults(shardcast_cli)
shardcast_front_end(shardcast_cli)

# shardcast-scene: generate, inspect and partition scenes.
add_executable(shardcast-scene main.cpp)
target_link_libraries(shardcast-scene PRIVATE shardcast::scene spdlog::spdlog fmt::fmt CLI11::CLI11
                                              nlohmann_json::nlohmann_json)
shardcast_target_defaults(shardcast-scene)
shardcast_front_end(shardcast-scene)

# shardcast-reference: the float64 reference caster, writing the frames of the conventions.
add_executable(shardcast-reference reference_main.cpp)
target_link_libraries(shardcast-reference PRIVATE shardcast::cli shardcast::image fmt::fmt
                                                  nlohmann_json::nlohmann_json)
shardcast_target_defaults(shardcast-reference)
shardcast_front_end(shardcast-reference)

install(TARGETS shardcast-scene shardcast-reference)
