# shardcast_worker: a worker's part of a cluster frame (cell_frame), the master's composite of
# the parts, and the wire codec of the ray-id batches that workers pass to each other. No MPI:
# the MPI ranks (worker/mpi) drive it, and the tests run a whole cluster in one process.
add_library(shardcast_worker
  cell_frame.cpp
  composite.cpp
  ray_ids.cpp
)
add_library(shardcast::worker ALIAS shardcast_worker)
target_include_directories(shardcast_worker PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(shardcast_worker
  PUBLIC shardcast::scene shardcast::gpu absl::status absl::statusor
  PRIVATE fmt::fmt)
shardcast_target_defaults(shardcast_worker)

# The MPI ranks: the protocol between master and workers, and a worker's life.
find_package(MPI REQUIRED COMPONENTS CXX)
add_library(shardcast_worker_mpi protocol.cpp worker_rank.cpp)
add_library(shardcast::worker_mpi ALIAS shardcast_worker_mpi)
target_link_libraries(shardcast_worker_mpi
  PUBLIC shardcast::worker MPI::MPI_CXX
  PRIVATE fmt::fmt spdlog::spdlog)
shardcast_target_defaults(shardcast_worker_mpi)

add_executable(shardcast-worker worker_main.cpp)
target_link_libraries(shardcast-worker PRIVATE shardcast::worker_mpi spdlog::spdlog fmt::fmt)
shardcast_target_defaults(shardcast-worker)
install(TARGETS shardcast-worker)
