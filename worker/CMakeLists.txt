# shardcast_worker: what a worker rank needs beside the GPU caster, starting with the wire codec
# of the ray-id batches that workers pass to each other. It knows no MPI yet.
add_library(shardcast_worker
  ray_ids.cpp
)
add_library(shardcast::worker ALIAS shardcast_worker)
target_include_directories(shardcast_worker PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(shardcast_worker
  PUBLIC shardcast::scene absl::status absl::statusor
  PRIVATE fmt::fmt)
shardcast_target_defaults(shardcast_worker)
