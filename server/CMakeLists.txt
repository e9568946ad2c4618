# The master (rank 0 of the MPI job), the gRPC service over it, and shardcast-server, their
# program (the service, or batch mode).
add_library(shardcast_master master.cpp)
add_library(shardcast::master ALIAS shardcast_master)
target_link_libraries(shardcast_master
  PUBLIC shardcast::worker_mpi
  PRIVATE fmt::fmt spdlog::spdlog)
shardcast_target_defaults(shardcast_master)

# The service without MPI in it: the cluster interface, the queue of the cluster thread and the
# gRPC handlers (the service tests link it with a fake cluster).
add_library(shardcast_service cluster.cpp render_queue.cpp service.cpp serve.cpp)
add_library(shardcast::service ALIAS shardcast_service)
target_link_libraries(shardcast_service
  PUBLIC shardcast::master shardcast::wire
  PRIVATE shardcast::image gRPC::grpc++_reflection absl::strings fmt::fmt spdlog::spdlog)
shardcast_target_defaults(shardcast_service)

add_executable(shardcast-server main.cpp)
target_link_libraries(shardcast-server PRIVATE shardcast::service shardcast::master shardcast::cli
                                               shardcast::image spdlog::spdlog fmt::fmt
                                               CLI11::CLI11 nlohmann_json::nlohmann_json)
shardcast_target_defaults(shardcast-server)
install(TARGETS shardcast-server)
