# The master (rank 0 of the MPI job) and shardcast-server, its program: batch mode now, the gRPC
# service next.
add_library(shardcast_master master.cpp)
add_library(shardcast::master ALIAS shardcast_master)
target_link_libraries(shardcast_master
  PUBLIC shardcast::worker_mpi
  PRIVATE fmt::fmt spdlog::spdlog)
shardcast_target_defaults(shardcast_master)

add_executable(shardcast-server main.cpp)
target_link_libraries(shardcast-server PRIVATE shardcast::master shardcast::cli shardcast::image
                                               spdlog::spdlog fmt::fmt CLI11::CLI11
                                               nlohmann_json::nlohmann_json)
shardcast_target_defaults(shardcast-server)
install(TARGETS shardcast-server)
