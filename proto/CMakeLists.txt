# The service's wire types: C++ messages and gRPC stubs generated at build time from the .proto
# files here, one library for the server and the clients; and the conversions to our own types.
include(ShardcastProto)
shardcast_grpc_library(shardcast_proto "${CMAKE_CURRENT_SOURCE_DIR}"
  shardcast/v1/shardcast.proto grpc/health/v1/health.proto)
add_library(shardcast::proto ALIAS shardcast_proto)

add_library(shardcast_wire convert.cpp address.cpp)
add_library(shardcast::wire ALIAS shardcast_wire)
target_link_libraries(shardcast_wire
  PUBLIC shardcast::proto shardcast::worker_messages shardcast::gpu_plan shardcast::scene
  PRIVATE fmt::fmt)
shardcast_target_defaults(shardcast_wire)
shardcast_front_end(shardcast_wire)
