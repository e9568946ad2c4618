# shardcast-render: renders a scene with the GPU caster, standalone (no MPI, no gRPC).
add_executable(shardcast-render main.cpp)
target_link_libraries(shardcast-render PRIVATE shardcast::gpu shardcast::image shardcast::scene shardcast::cli
                                               spdlog::spdlog fmt::fmt CLI11::CLI11
                                               nlohmann_json::nlohmann_json)
shardcast_target_defaults(shardcast-render)
shardcast_front_end(shardcast-render)
install(TARGETS shardcast-render)
