# The master (rank 0 of the MPI job) and MpiCluster, the cluster it makes of the job's workers:
# MPI, and no GL (the master never renders).
add_library(shardcast_master master.cpp master_frame.cpp master_recovery.cpp master_placement.cpp
  mpi_cluster.cpp)
add_library(shardcast::master ALIAS shardcast_master)
target_include_directories(shardcast_master PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(shardcast_master
  PUBLIC shardcast::worker_messages shardcast::gpu_plan shardcast::scene
  PRIVATE shardcast::composite shardcast::transport fmt::fmt spdlog::spdlog)
shardcast_target_defaults(shardcast_master)
shardcast_front_end(shardcast_master)

# The service without MPI or GL in it: the cluster interface, the queue of the cluster thread,
# the gRPC handlers and the serving loop (the service tests drive them with a fake cluster).
add_library(shardcast_service interaction.cpp render_queue.cpp service.cpp serve.cpp)
add_library(shardcast::service ALIAS shardcast_service)
target_link_libraries(shardcast_service
  PUBLIC shardcast::wire shardcast::worker_messages shardcast::gpu_plan
  PRIVATE shardcast::image gRPC::grpc++_reflection absl::strings fmt::fmt spdlog::spdlog)
shardcast_target_defaults(shardcast_service)
shardcast_front_end(shardcast_service)

add_executable(shardcast-server main.cpp work_costs.cpp)
target_link_libraries(shardcast-server PRIVATE shardcast::service shardcast::master
                                               shardcast::transport shardcast::cli
                                               shardcast::image spdlog::spdlog fmt::fmt
                                               CLI11::CLI11 nlohmann_json::nlohmann_json)
shardcast_target_defaults(shardcast-server)
shardcast_front_end(shardcast-server)
install(TARGETS shardcast-server)
