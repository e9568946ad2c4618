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
