# The service: the wire's conversions (wire_test), in-process over a fake cluster
# (service_test), and end to end under a real mpiexec cluster through the shardcast client
# (service_cluster_test).
shardcast_test(wire_test ONE_PROCESS FRONT_END wire_test.cpp)
target_link_libraries(wire_test PRIVATE shardcast::wire)

shardcast_test(service_test ONE_PROCESS FRONT_END service_test.cpp)
target_link_libraries(service_test PRIVATE shardcast::service shardcast::client shardcast::image)

include(ShardcastProto)
shardcast_grpc_library(reflection_probe "${CMAKE_CURRENT_SOURCE_DIR}"
  grpc/reflection/v1alpha/reflection_probe.proto)
shardcast_test(service_cluster_test FRONT_END ONE_PROCESS COST 40 service_cluster_test.cpp)
target_link_libraries(service_cluster_test PRIVATE shardcast::client shardcast::image
                                                   reflection_probe nlohmann_json::nlohmann_json)
target_compile_definitions(service_cluster_test PRIVATE
  SHARDCAST_SERVER="$<TARGET_FILE:shardcast-server>"
  SHARDCAST_WORKER="$<TARGET_FILE:shardcast-worker>"
  SHARDCAST_CLIENT="$<TARGET_FILE:shardcast>"
  SHARDCAST_RENDER="$<TARGET_FILE:shardcast-render>")
add_dependencies(service_cluster_test shardcast-server shardcast-worker shardcast shardcast-render)
